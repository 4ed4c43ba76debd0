"""`anc-audio bench`: what it times is the controller's own work, and its figures are consistent."""

import numpy as np

from anc_audio import bench
from anc_audio.control import kernels
from anc_audio.control.felms import Felms


def test_flop_count_is_the_products_of_the_felms():
    """Multiply-adds per adapting sample: e (windows of [p u] x GH), f (windows of e x H), u and the gradient."""
    Ni, Mo, A, K, L, J = 3, 4, 5, 6, 7, 8
    fe = Felms(np.zeros((L, Mo, Ni)), np.zeros((L - 2, Mo, A)), np.zeros((J, Mo, A)), K)
    assert fe.flops_per_sample() == 2 * (L * (Ni + A) * Mo + J * Mo * A + 2 * K * A)
    assert fe.GH.size == L * (Ni + A) * Mo and fe.Hm.size == J * Mo * A


def test_bench_case_figures_are_consistent():
    rig = bench.synthetic_rig("tiny", 3, 2, 2, 8, update=4, precision="float32")
    res = bench.run([rig], taps=8, repeats=3)
    case = res["cases"][0]
    for key in ("name", "inner", "outer", "actuators", "taps", "control_rate_hz", "us_per_sample",
                "core_fraction", "gflops", "numpy_ratio"):
        assert key in case
    assert (case["inner"], case["outer"], case["actuators"], case["taps"]) == (3, 2, 2, 8)
    assert case["update"] == 4 and case["precision"] == "float32" and case["blocksize"] == 256
    # one core's fraction at real time = per-sample time x control samples per second
    assert np.isclose(case["core_fraction"], case["us_per_sample"] * 1e-6 * case["control_rate_hz"], rtol=1e-9)
    assert np.isclose(case["numpy_ratio"], case["numpy_us_per_sample"] / case["felms_us_per_sample"])
    # the fraction of the roofline timed in turn with the block (the median of the repeats' ratios): near the
    # ratio of the medians, whatever the machine's drift between the two
    assert 0.5 < case["gemm_fraction"] * case["gemm_peak_gflops"] / case["gflops"] < 2.0
    assert res["gemm_peak_gflops"] > 0 and res["simulator_realtime_factor"] is None
    from anc_audio.dsp import gemm

    assert case["products"] == ("packed" if gemm.suits_host() else "blas")  # any samples per call


def test_bench_sweeps_the_block(tmp_path, capsys):
    """--blocks: every case at each block, its JSON with its block, the table's row per rig the cases' core
    fractions in the order of the blocks, the figure written."""
    from anc_audio.figures import bench_figure
    from anc_audio.report import print_bench

    rigs = [bench.synthetic_rig(name, *sizes, 8, update=4, precision="float32")
            for name, sizes in (("tiny", (3, 2, 2)), ("small", (6, 5, 4)))]
    res = bench.sweep(rigs, [64, 200], taps=8, repeats=1)
    assert res["blocks"] == [64, 200] and [(c["name"], c["blocksize"]) for c in res["cases"]] == [
        ("tiny", 64), ("small", 64), ("tiny", 200), ("small", 200)]
    assert res["by_block"] == {"tiny": [res["cases"][0]["core_fraction"], res["cases"][2]["core_fraction"]],
                               "small": [res["cases"][1]["core_fraction"], res["cases"][3]["core_fraction"]]}
    assert all(c["state_after"] == "adapting" for c in res["cases"])
    print_bench(res)
    out = capsys.readouterr().out
    row = [line for line in out.splitlines() if line.startswith("│  tiny │")][-1]  # the sweep's table
    assert row.split("│")[2:4] == [f" {v:.3f} " for v in res["by_block"]["tiny"]]
    assert out.count("the FELMS's large products: tiny") == 1
    assert bench_figure(res, tmp_path / "blocks.png").stat().st_size > 10000


def test_the_bench_says_which_products_the_felms_ran(monkeypatch):
    from anc_audio.dsp import gemm

    monkeypatch.setattr(gemm, "suits_host", lambda: True)
    rig = bench.synthetic_rig("wide", 3, 2, 2, 8, update=16, precision="float32", blocksize=64)
    assert bench.controller_case(rig, repeats=1, numpy_samples=5)["products"] == "packed"
    monkeypatch.setattr(gemm, "suits_host", lambda: False)
    assert bench.controller_case(rig, repeats=1, numpy_samples=5)["products"] == "blas"


def test_the_numpy_baseline_is_the_felms():
    """The NumPy per-sample form the ratio is against computes the same filter as the kernel (one sample)."""
    from naive import felms as reference

    rng = np.random.default_rng(0)
    paths = {k: 0.1 * rng.standard_normal((5, 3, 2)) for k in ("G", "H_i", "H")}
    paths["G"] = 0.1 * rng.standard_normal((5, 3, 4))
    p, x = rng.standard_normal((40, 4)), rng.standard_normal((40, 1))
    u_ref, e_ref, W_ref = reference(p, x, paths["G"], paths["H_i"], paths["H"], np.zeros((6, 2, 1)), 1e-9, 1.0)
    u, e, W = bench.numpy_felms(paths, 6, p, x[:, 0], 1e-9)
    assert np.abs(u - u_ref).max() < 1e-12 and np.abs(e - e_ref).max() < 1e-12
    assert np.abs(W - W_ref[:, :, 0]).max() < 1e-18


def test_every_timed_block_adapts_or_the_bench_fails_loudly(monkeypatch):
    """The bench times a controller as a run leaves it: adapting, its filters moving. A controller that
    diverged, stopped or froze during the timing (as when its baseline level was 1e-30) is an error."""
    import pytest

    from anc_audio.control.controller import Controller
    from anc_audio.errors import ControlError

    rig = bench.synthetic_rig("tiny", 3, 2, 2, 8, update=4, precision="float32")
    case = bench.controller_case(rig, repeats=3)
    assert case["state_after"] == "adapting"
    real = Controller.start_control

    def no_baseline(self):  # the bench before: control started before any block measured the level
        real(self)
        self.fs[kernels.BASELINE] = 1e-30

    monkeypatch.setattr(Controller, "start_control", no_baseline)
    with pytest.raises(ControlError, match=r"^bench tiny: the controller was 'diverged' \(estimated error rose far "
                                           r"above its level before control\) after the timed blocks"):
        bench.controller_case(rig, repeats=3)
