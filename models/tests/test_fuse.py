"""cumodels.fuse: the inference rewrites compute what the training modules compute."""

import json
import shutil
from pathlib import Path

import pytest
import torch

from cumodels import export, fuse, train
from cumodels.network import MLP

from tiny import tiny_cfg


def _scramble_bn(*modules):
    """Non-trivial BatchNorm statistics and affine terms, negative scales included, so that the
    fold and the max/bias exchange are tested on a graph where they matter."""
    g = torch.Generator().manual_seed(1)
    for mod in modules:
        for m in mod.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                with torch.no_grad():
                    m.running_mean.uniform_(-0.3, 0.3, generator=g)
                    m.running_var.uniform_(0.05, 3.0, generator=g)
                    m.weight.uniform_(-1.5, 1.5, generator=g)
                    m.bias.uniform_(-0.3, 0.3, generator=g)


@pytest.mark.parametrize("last_act", [True, False], ids=["last-relu", "last-linear"])
@pytest.mark.parametrize("widths", [[8], [8, 8, 16]], ids=["one-layer", "three-layers"])
@pytest.mark.parametrize("with_feat", [False, True], ids=["xyz", "xyz+features"])
def test_fused_mlp_equals_the_mlp(widths, with_feat, last_act):
    torch.manual_seed(0)
    c = 5
    mlp = MLP(3 + (c if with_feat else 0), widths, last_act=last_act)
    _scramble_bn(mlp)
    mlp.eval()
    f = fuse.FusedMLP(mlp)
    xyz = torch.randn(2, 40, 3) * 20  # camera-frame scale: the offsets must not cancel
    feat = torch.randn(2, 40, c) if with_feat else None
    centers = torch.randint(0, 40, (2, 7))
    group = torch.randint(0, 40, (2, 7, 6))
    from cumodels.network import batched_gather

    new_xyz = batched_gather(xyz, centers)
    with torch.no_grad():
        ref = mlp.grouped_pool(xyz, feat, new_xyz, group)
        got = f.grouped_pool(xyz, feat, new_xyz, group)
        assert got.shape == ref.shape
        torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
        x = torch.randn(3, 11, mlp.net[0].in_features)
        torch.testing.assert_close(f(x), mlp(x), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(f.pool(x, 1), mlp.pool(x, 1), rtol=1e-5, atol=1e-5)
    # the last bias and ReLU after the max is exact, not approximately right: relu(max + b)
    y = torch.randn(4, 9, 6)
    b = torch.randn(6)
    assert torch.equal(torch.relu(y + b).amax(1), torch.relu(y.amax(1) + b))


def test_fused_networks_equal_the_training_networks_and_leave_them_alone():
    torch.manual_seed(0)
    cfg = tiny_cfg()
    rpn, rcnn = train.build_models(cfg)
    _scramble_bn(rpn, rcnn)
    rpn.eval()
    rcnn.eval()
    feeds, r_feeds = export.sample_inputs(cfg, rpn, 0)
    n_sa = sum(1 for sa in cfg.rcnn.sa if sa.npoint != -1)
    pairs = [(export.RPNExport(rpn, cfg), export.RPNExport(fuse.fuse(rpn), cfg), feeds),
             (export.RCNNExport(rcnn, n_sa), export.RCNNExport(fuse.fuse(rcnn), n_sa), r_feeds)]
    with torch.no_grad():
        for ref_m, fused_m, f in pairs:
            args = [torch.as_tensor(v) for v in f.values()]
            for r, g in zip(ref_m(*args), fused_m(*args)):
                torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-4)
    # the training modules keep their BatchNorm; the fused copies have none
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in rpn.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in fuse.fuse(rpn).modules())
    assert not any(isinstance(m, MLP) for m in fuse.fuse(rcnn).modules())
    assert sum(isinstance(m, fuse.FusedFP) for m in fuse.fuse(rpn).modules()) == len(cfg.rpn.fp)


def test_fused_graphs_have_no_batchnorm_and_say_so(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_cfg()
    rpn, rcnn = train.build_models(cfg)
    _scramble_bn(rpn, rcnn)
    fused = export.export_bundle(cfg, rpn, rcnn, tmp_path / "f", {"loss": "corner-laplace"})
    plain = export.export_bundle(cfg, rpn, rcnn, tmp_path / "p", {"loss": "corner-laplace"}, fused=False)
    for g in ("rpn", "rcnn"):
        assert "BatchNormalization" not in fused["onnx"]["ops"][g]
        assert "BatchNormalization" in plain["onnx"]["ops"][g]
    assert fused["onnx"]["rewrites"] == fuse.DESCRIPTION and "rewrites" not in plain["onnx"]
    for m in (fused, plain):  # both measured against the unfused PyTorch modules
        for g, d in m["parity_max_abs_diff"].items():
            assert max(d.values()) < 1e-4, (g, d)


def test_rebuild_keeps_the_bundle_but_its_graphs(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_cfg()
    rpn, rcnn = train.build_models(cfg)
    _scramble_bn(rpn, rcnn)
    b = tmp_path / "b"
    export.export_bundle(cfg, rpn, rcnn, b, {"loss": "corner-laplace"}, fused=False)
    (b / "torch").mkdir()
    torch.save(rpn.state_dict(), b / "torch" / "rpn.pt")
    torch.save(rcnn.state_dict(), b / "torch" / "rcnn.pt")
    old = json.loads((b / "model.json").read_text())
    old["calibration"] = {"method": "isotonic", "stands": "for the maps cu calibrate writes"}
    (b / "model.json").write_text(json.dumps(old, indent=2) + "\n")
    new = export.rebuild(b)
    on_disk = json.loads((b / "model.json").read_text())
    assert on_disk == new
    assert {k for k in old if old[k] != new[k]} <= set(export.GRAPH_KEYS)
    assert new["calibration"] == old["calibration"] and new["training"] == old["training"]
    assert new["sha256"]["rcnn.onnx"] != old["sha256"]["rcnn.onnx"]
    assert "BatchNormalization" not in new["onnx"]["ops"]["rcnn"]
    for f in ("rpn.onnx", "rcnn.onnx"):
        assert new["sha256"][f] == export.sha256(b / f)
    assert sorted(p.name for p in b.iterdir()) == ["model.json", "rcnn.onnx", "rpn.onnx", "torch"]
    (b / "torch" / "rcnn.pt").unlink()
    with pytest.raises(FileNotFoundError, match="torch/rcnn.pt"):
        export.rebuild(b)


MODELS = Path(__file__).resolve().parents[1]
DEFAULT = MODELS / "lite8k-roof5"


def test_the_embedded_default_is_its_weights_rebuilt(tmp_path):
    """The default bundle's graphs are exactly what `cumodels.export --rebuild` makes of its
    committed PyTorch weights: no hand-edited or stale graph is shipped."""
    b = tmp_path / DEFAULT.name
    shutil.copytree(DEFAULT, b)
    committed = json.loads((DEFAULT / "model.json").read_text())
    assert committed["onnx"].get("rewrites") == fuse.DESCRIPTION
    new = export.rebuild(b)
    assert new["sha256"] == committed["sha256"]
    # the parity figures are ONNX Runtime's sums on 2 threads: compared with a tolerance
    same = lambda m: {k: v for k, v in m.items() if k != "parity_max_abs_diff"}  # noqa: E731
    assert same(new) == same(committed)
    for g, d in committed["parity_max_abs_diff"].items():
        for k, v in d.items():
            assert new["parity_max_abs_diff"][g][k] == pytest.approx(v, rel=0.5, abs=1e-6), (g, k)


def test_bench_graphs_times_both_graphs_of_two_bundles(capsys):
    """models/scripts/bench_graphs.py on the untrained test bundle against itself:
    every index feed inside its range (ONNX Runtime refuses one outside), a ratio per graph."""
    import importlib.util

    random_lite = MODELS.parent / "crates" / "cu-infer" / "tests" / "data" / "random-lite"
    spec = importlib.util.spec_from_file_location("bench_graphs", MODELS / "scripts" / "bench_graphs.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main([str(random_lite), str(random_lite), "--runs", "2"])
    out = capsys.readouterr().out
    assert out.count("B / A") == 2 and "rpn:" in out and "rcnn:" in out
