"""TNT's network on ONNX Runtime: the same function as the torch modules, with less overhead per operation.

A planning step's batch is small (16 agents, ~6,000 candidates), so eager torch spends much of
``predict`` dispatching ~100 small operations. ONNX Runtime runs the exported graph with fused
kernels and a thread count of its own per session (BENCHMARKS.md, "At a glance": latency against its budget).

The graph is exported from ``inference.network_outputs`` the first time it is needed, and again
whenever the weights have changed since (a model trained after it predicted).
"""

from __future__ import annotations

import io
import operator
import warnings

import numpy as np
import onnx
import onnxruntime
import torch
from torch import nn

from predictor.features import NUM_FEATURES
from predictor.inference import NETWORK_INPUTS, NETWORK_OUTPUTS, network_outputs
from predictor.models.tnt_net import TNTNet

OPSET = 17
_VERSION = operator.attrgetter("_version")  # a tensor's in-place modification count


class _Network(nn.Module):
    """``network_outputs`` with positional inputs, as the exporter wants them."""

    def __init__(self, net: TNTNet, num_targets: int):
        super().__init__()
        self.net, self.num_targets = net, num_targets

    def forward(self, *inputs: torch.Tensor):
        return network_outputs(self.net, dict(zip(NETWORK_INPUTS, inputs)), self.num_targets)


def _dummy_batch(net: TNTNet, num_targets: int) -> tuple[torch.Tensor, ...]:
    """A small valid batch to trace with: 2 samples, 3 polylines of 4 vectors, ``num_targets`` candidates."""
    samples, polylines, vectors, context, candidates = 2, 3, 4, 2, num_targets
    return (
        torch.zeros(polylines, vectors, NUM_FEATURES),
        torch.ones(polylines, vectors, dtype=torch.bool),
        torch.tensor([[0, 2], [1, 2]]),
        torch.ones(samples, context, dtype=torch.bool),
        torch.zeros(samples, context, 4),
        torch.randn(samples, candidates, 2, generator=torch.Generator().manual_seed(0)),
        torch.zeros(samples, candidates, 2),
        torch.ones(samples, candidates, dtype=torch.bool),
        torch.ones(samples),
    )


class OnnxNetwork:
    """An ONNX Runtime session of ``net``'s inference graph.

    :param net: the network (exported in eval mode, its current weights)
    :param num_targets: M, the targets stage 1 keeps
    :param threads: the session's intra-op threads (None: ONNX Runtime's default, one per core)
    """

    def __init__(self, net: TNTNet, num_targets: int, threads: int | None = 1):
        self.net, self.num_targets = net, num_targets
        self.tensors = weight_tensors(net)  # listed once: weights_changed runs before every predict
        self.weights_version = list(map(_VERSION, self.tensors))
        buffer = io.BytesIO()
        module = _Network(net, num_targets).eval()
        dynamic = {
            "polylines": {0: "polylines", 1: "vectors"}, "vector_mask": {0: "polylines", 1: "vectors"},
            "context": {0: "samples", 1: "context"}, "context_mask": {0: "samples", 1: "context"}, "poses": {0: "samples", 1: "context"},
            "candidates": {0: "samples", 1: "candidates"}, "candidate_directions": {0: "samples", 1: "candidates"},
            "candidate_mask": {0: "samples", 1: "candidates"}, "speeds": {0: "samples"},
        }  # fmt: skip
        with torch.no_grad(), warnings.catch_warnings():
            # Tracing fixes top-M's M = min(M, candidates) at M; ``run`` pads the candidates to M.
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            torch.onnx.export(
                module, _dummy_batch(net, num_targets), buffer, input_names=list(NETWORK_INPUTS), output_names=list(NETWORK_OUTPUTS),
                dynamic_axes=dynamic, opset_version=OPSET, dynamo=False,
            )  # fmt: skip
        model = onnx.load_from_string(buffer.getvalue())
        onnx.checker.check_model(model)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 0 if threads is None else int(threads)
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # no busy-waiting threads on a busy machine
        self.session = onnxruntime.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
        self.inputs = [i.name for i in self.session.get_inputs()]  # an encoder that ignores the poses has no such input

    def weights_changed(self, net: torch.nn.Module) -> bool:
        """Whether the session no longer holds ``net``'s weights: a parameter or buffer modified in place since the
        export (an optimiser step, ``load_state_dict``). Reads the tensors listed at the export, not the modules again:
        a parameter or submodule replaced whole is not seen (``TNT._onnx`` exports anew for a new network)."""
        return net is not self.net or list(map(_VERSION, self.tensors)) != self.weights_version  # C loops, no generator

    def run(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``NETWORK_OUTPUTS`` for a padded batch (``Samples.pad``'s arrays)."""
        short = self.num_targets - batch["candidates"].shape[1]
        if short > 0:  # the graph's top-M needs M candidates; padding ones are masked out
            batch = dict(batch)
            batch["candidates"] = np.pad(batch["candidates"], ((0, 0), (0, short), (0, 0)))
            batch["candidate_directions"] = np.pad(batch["candidate_directions"], ((0, 0), (0, short), (0, 0)))
            batch["candidate_mask"] = np.pad(batch["candidate_mask"], ((0, 0), (0, short)))
        outputs = self.session.run(list(NETWORK_OUTPUTS), {name: batch[name] for name in self.inputs})
        return dict(zip(NETWORK_OUTPUTS, outputs))


def weight_tensors(net: torch.nn.Module) -> list[torch.Tensor]:
    """Every parameter and buffer of ``net``, the tensors whose in-place changes ``OnnxNetwork.weights_changed`` sees."""
    return [t for module in net.modules() for t in (*module._parameters.values(), *module._buffers.values()) if t is not None]
