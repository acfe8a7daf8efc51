"""The predictor's figures: the calibration of its mode probabilities (``tnt-plan eval-live`` / ``eval-pred``
reports) and its learning curves (the per-epoch history ``train`` writes, read by ``load_history``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator, PercentFormatter

from tnt_plan.evaluate.report.plots.inputs import describe, read_input, require
from tnt_plan.evaluate.report.plots.style import LEGEND_BELOW, new_figure, save_figure
from tnt_plan.scene import DT


def reliability_figure(reports: list[dict], path: str | Path) -> Path:
    """The calibration of eval-live / eval-pred reports, per scenario: how often the likeliest mode, stated at p, lay
    within 2 m (left); how often the mode given p was the closest one, every mode pooled (middle); and the closest
    mode's 90 % error along and across it per horizon step (right).

    :param reports: eval-live or eval-pred ``--json`` reports (each scenario must have a "calibration" entry with
        the likeliest mode's reliability)
    """
    entries = {}
    for report in reports:
        require(report, ("scenarios",), "an eval-live or eval-pred report")
    several_views = len({r.get("view", "windows") for r in reports}) > 1
    for report in reports:
        view = report.get("view", "windows")
        for scenario, entry in report["scenarios"].items():
            if scenario == "all":
                continue
            if "likeliest" not in entry.get("calibration", {}):
                raise ValueError(f"the {view} report of {scenario} has no likeliest-mode calibration (made before it was measured?)")
            entries[f"{scenario} ({view})" if several_views else scenario] = entry["calibration"]
    if not entries:
        raise ValueError("no scenario with a calibration in the reports")
    figure, axes = new_figure(1, 3, (16, 4.8))
    top, pooled, right = axes[0]
    for ax in (top, pooled):
        ax.plot([0, 1], [0, 1], color="0.6", linestyle=":", linewidth=1, label="calibrated")
    for i, (name, calibration) in enumerate(entries.items()):
        color = f"C{i}"
        likeliest = calibration["likeliest"]
        for ax, r, label in (
            (top, likeliest, f"{name}: ECE {likeliest['ece']:.3f}, Brier {calibration['brier']:.3f}"),
            (pooled, calibration["reliability"], f"{name}: ECE {calibration['reliability']['ece']:.3f}"),
        ):
            used = np.array(r["counts"]) >= 20  # a bin of a few modes says little
            ax.plot(np.array(r["confidence"])[used], np.array(r["frequency"])[used], marker="o", color=color, label=label)
        errors = calibration["errors"]
        most = max(range(len(errors["counts"])), key=lambda b: errors["counts"][b])
        q90 = errors["quantiles"].index(0.9)
        steps = np.arange(1, len(errors["along"][most][q90]) + 1) * DT
        within = f"p {errors['edges'][most]:g}-{errors['edges'][most + 1]:g}"
        right.plot(steps, errors["along"][most][q90], color=color, label=f"{name} ({within}): along")
        right.plot(steps, errors["across"][most][q90], color=color, linestyle="--", label=f"{name} ({within}): across")
    for ax in (top, pooled):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(frameon=False, fontsize=8, loc="upper left")
    top.set_xlabel("the likeliest mode's probability p (bin mean)")
    top.set_ylabel("how often it lay within 2 m at 3 s")
    top.set_title("the likeliest mode: within 2 m p of the time?", loc="left", fontsize=11)
    pooled.set_xlabel("mode probability p, every mode (bin mean)")
    pooled.set_ylabel("how often that mode was the closest")
    pooled.set_title("every mode pooled (bins of 20+ modes)", loc="left", fontsize=11)
    right.set_xlabel("horizon (s)")
    right.set_ylabel("90 % quantile of |error| (m)")
    right.set_title("the closest mode's error (its most common p bin)", loc="left", fontsize=11)
    right.legend(frameon=False, fontsize=7, ncol=2)
    return save_figure(figure, path)


def _modes(history: list[dict]) -> int:
    """K of the validation metrics: the largest k with a ``val_min_fde_k<k>`` key (k1 is the single best mode)."""
    ks = [int(key.removeprefix("val_min_fde_k")) for key in history[0] if key.startswith("val_min_fde_k")]
    if not ks:
        raise ValueError("the training history has no 'val_min_fde_k<K>' key (was it written by predictor.train?)")
    return max(ks)


def learning_curve_figure(history: list[dict], path: str | Path, title: str | None = None) -> Path:
    """Training loss terms and validation minADE_K / minFDE_K / miss rate by epoch, with the best epoch marked.

    :param history: one dict per epoch, as ``predictor.train.train`` records it (``epoch``, ``loss_*``, ``val_*``)
    :param path: the figure to write (``style.FORMATS``)
    :param title: the figure's title (default: "TNT training")
    :return: ``path``
    """
    if not isinstance(history, (list, tuple)) or not history:
        raise ValueError("the training history is empty")
    k = _modes(history)
    metrics = {f"val_min_ade_k{k}": f"minADE$_{k}$", f"val_min_fde_k{k}": f"minFDE$_{k}$"}
    losses = _loss_keys(history, metrics)
    epochs = _epoch_column(history, "epoch")
    fde = _epoch_column(history, f"val_min_fde_k{k}")
    if np.all(np.isnan(fde)):
        raise ValueError(f"every epoch's val_min_fde_k{k} is missing or NaN")
    best = int(np.nanargmin(fde))
    figure, axes = new_figure(1, 2, (11, 4.2), sharex=True)
    left, right = axes[0]
    _plot_losses(left, history, epochs, losses)
    handles, labels = _plot_validation(right, history, epochs, metrics, k)
    for ax in (left, right):
        ax.axvline(epochs[best], color="0.4", linestyle=":", linewidth=1)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    right.scatter([epochs[best]], [fde[best]], s=80, facecolors="none", edgecolors="black", zorder=4)
    handles.append(right.scatter([], [], s=80, facecolors="none", edgecolors="black"))
    labels.append(f"best epoch {epochs[best]:g}: minFDE$_{k}$ {fde[best]:.2f} m")
    right.legend(handles, labels, ncols=2, **LEGEND_BELOW)
    figure.suptitle(_learning_curve_title(history, title), fontsize=11)
    return save_figure(figure, path)


def _loss_keys(history: list[dict], metrics: dict) -> list[str]:
    """The history's ``loss_*`` keys (those of its first epoch), once every epoch record is known to have them, its
    epoch and ``metrics``."""
    losses = [key for key in history[0] if key.startswith("loss_")]
    if not losses:
        raise ValueError("the training history has no 'loss_*' key")
    for index, record in enumerate(history):
        require(record, ["epoch", *losses, *metrics], f"epoch record {index}")
    return losses


def _epoch_column(history: list[dict], key: str) -> np.ndarray:
    """``key``'s value per epoch, NaN where it is missing or None."""
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in history])


def _plot_losses(ax, history: list[dict], epochs: np.ndarray, losses: list[str]) -> None:
    """The training loss terms by epoch, on a log scale, with their legend below."""
    # The total first and thickest; s1 is the sum of s1_cls and s1_offset, so draw the parts dashed.
    for key in sorted(losses, key=lambda name: (name != "loss_total", name)):
        name = key.removeprefix("loss_")
        style = {"linewidth": 2.2} if name == "total" else {"linestyle": "--"} if name.startswith("s1_") else {}
        # markers: one epoch still shows
        ax.plot(epochs, _epoch_column(history, key), marker="o", markersize=2.5, label=name, **style)
    ax.set_yscale("log")
    ax.set_ylabel("training loss (mean over batches)")
    ax.set_title("training loss terms", loc="left", fontsize=10)
    ax.legend(ncols=3, **LEGEND_BELOW)


def _plot_validation(ax, history: list[dict], epochs: np.ndarray, metrics: dict, k: int) -> tuple[list, list]:
    """The validation metrics by epoch and, where the history has it, the miss rate on a twin axis; the legend's
    handles and labels so far (the caller adds the best epoch's)."""
    for key, label in metrics.items():
        ax.plot(epochs, _epoch_column(history, key), marker="o", markersize=3, label=label)
    ax.set_ylabel("validation error (m)")
    ax.set_title(f"validation, K = {k}", loc="left", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    miss = f"val_miss_rate_k{k}"
    if miss in history[0]:
        # A rate next to metres: its own axis on the right.
        twin = ax.twinx()
        twin.plot(epochs, _epoch_column(history, miss), color="C3", marker="s", markersize=3, linestyle=":",
                  label=f"miss rate (K = {k})")  # fmt: skip
        twin.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        twin.set_ylim(bottom=0)
        twin.set_ylabel("miss rate")
        more_handles, more_labels = twin.get_legend_handles_labels()
        handles, labels = handles + more_handles, labels + more_labels
    return handles, labels


def _learning_curve_title(history: list[dict], title: str | None) -> str:
    """The title, with the number of epochs and the training time where the history has it."""
    seconds = np.nansum(_epoch_column(history, "seconds"))
    note = "" if seconds == 0 else f", {seconds:.0f} s" if seconds < 120 else f", {seconds / 60:.0f} min"
    return f"{title or 'TNT training'} ({len(history)} epoch{'s' if len(history) > 1 else ''}{note})"


def load_history(path: str | Path) -> list[dict]:
    """The per-epoch history from a training state file (``OUT.state``) or a JSON file.

    :param path: ``OUT.state`` written by ``predictor.train.train`` (a torch file with a "history" key), or JSON
        holding either the list of epoch records or ``{"history": [...], ...}`` (``OUT.history.json``, or what
        ``train`` returns)
    :return: the list of epoch records
    """
    path = Path(path)
    expected = describe("history")
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not {expected}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist (expected {expected})") from None
    except OSError as error:
        raise ValueError(f"{path} is not readable ({error}): expected {expected}") from None
    if not raw.strip():
        raise ValueError(f"{path} is empty: expected {expected}")
    if raw.lstrip()[:1] in (b"[", b"{"):
        content = read_input(path, "history")
    else:
        import torch  # only here: plotting a JSON history must not need torch

        try:
            # weights_only: the state holds tensors, numbers and lists only, so no pickled code needs to run.
            content = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises pickle, zip and runtime errors alike for a file it cannot read
            raise ValueError(f"{path} is neither JSON nor a readable torch state file ({error or type(error).__name__}): "
                             f"expected {expected}") from None  # fmt: skip
    if isinstance(content, dict):
        if "history" not in content:
            raise ValueError(f"{path} holds a dict without a 'history' key")
        content = content["history"]
    if not isinstance(content, list) or not all(isinstance(record, dict) for record in content):
        raise ValueError(f"{path}: the history is not a list of per-epoch dicts")
    return content
