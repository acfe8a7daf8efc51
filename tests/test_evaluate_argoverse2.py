import numpy as np

from predictor.tnt import TNT
from tnt_plan.evaluate.bench.argoverse2 import av2_domain_gap


def test_shipped_tnt_predicts_on_real_argoverse_scenes(shared_data):
    report = av2_domain_gap(shared_data / "argoverse2", TNT())
    scored = {sid: e for sid, e in report["scenarios"].items() if e["agents"]}
    assert len(scored) == 3 and len(report["scenarios"]) == 4, "three scenarios have futures, the test-split one has none"
    for entry in scored.values():
        for name in ("tnt_k1", "tnt_k6", "cv"):
            assert np.isfinite(entry[name]["min_fde"]) and entry[name]["min_fde"] >= 0
        assert entry["tnt_k6"]["min_fde"] <= entry["tnt_k1"]["min_fde"] + 1e-9
