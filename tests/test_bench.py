"""The benchmark scripts run and write their documented columns (no assertion on timings)."""

import pandas as pd
import pytest
import torch

from quadmppi.bench import mppi as bench_mppi
from quadmppi.bench import sim as bench
from quadmppi.core.errors import ConfigError


def test_mppi_benchmark_writes_the_design_columns(tmp_path):
    out = tmp_path / "bench.csv"
    df = bench_mppi.bench(models=("analytical", "mlp-paper"), kt=((16, 4),), episodes=(1, 2), repeats=2,
                          compile_ours=False, out=out, peers=("pytorch_mppi",))
    for col in ("impl", "model", "K", "T", "episodes", "device", "ms_per_step", "ms_per_episode", "faster_peer"):
        assert col in df.columns
    assert set(df.impl) == {"quadmppi", "pytorch_mppi"}
    assert out.exists()
    ours = df[df.impl == "quadmppi"]
    assert ours.peer_over_ours.notna().all() and (ours.ms_per_step > 0).all()
    assert set(ours.faster_peer) == {"pytorch_mppi"}
    assert df[df.model == "mlp-paper"].mlp_gflops.notna().all()


@pytest.mark.slow
def test_mppi_benchmark_has_the_compiled_peer_in_every_row_and_the_ratio_against_the_faster(tmp_path):
    """pytorch_mppi's own MPPI.compile(), for MPPI (E = 1) and MPPI_Batched (E = 2); ~1 min (two compilations)."""
    df = bench_mppi.bench(models=("analytical",), kt=((16, 4),), episodes=(1, 2), repeats=2, compile_ours=False)
    assert set(df.impl) == {"quadmppi", "pytorch_mppi", "pytorch_mppi-compiled"}
    for impl in ("quadmppi", "pytorch_mppi", "pytorch_mppi-compiled"):  # every implementation in every row
        assert sorted(df[df.impl == impl].episodes) == [1, 2]
    ours = df[df.impl == "quadmppi"]
    for r in ours.itertuples():  # every ratio is against the faster peer of the same row
        peers = df[(df.model == r.model) & (df.K == r.K) & (df["T"] == r.T) & (df.episodes == r.episodes)
                   & df.impl.isin(bench_mppi.PEERS)].set_index("impl").ms_per_step
        assert r.faster_peer == peers.idxmin()
        assert r.peer_over_ours == pytest.approx(peers.min() / r.ms_per_step)
    assert df[df.impl != "quadmppi"].peer_over_ours.isna().all()


def test_the_peer_rolls_out_our_model_for_every_sample_and_step_one_and_several_episodes():
    """pytorch_mppi as the benchmark builds it: T calls of our model's step on E·K states per command, RPM in range."""
    model = bench_mppi.make_model("analytical", "cpu")
    seen = []
    step = model.step
    model.step = lambda x, u: seen.append(x.shape) or step(x, u)
    K, T = 64, 5
    with torch.inference_mode():
        for E, shape in ((1, (4,)), (2, (2, 4))):
            seen.clear()
            x0 = torch.zeros(E, 13)
            x0[:, 2], x0[:, 6] = 1.0, 1.0
            u = bench_mppi.peer_mppi(model, K, T, E, "cpu", compiled=False)(x0)
            assert tuple(u.shape) == shape
            assert ((u >= -1.0) & (u <= model.params.max_rpm + 1.0)).all()  # a weighted mean: rounding
            assert len(seen) == T and all(s.numel() == E * K * 13 for s in seen), seen


def test_mppi_benchmark_rejects_an_unknown_peer():
    with pytest.raises(ConfigError, match=r"peers=\('acados',\) must be a non-empty subset"):
        bench_mppi.bench(peers=("acados",))


def test_sim_benchmark_reports_both_backends():
    rows = bench.bench_sim(repeats=1, control_steps=2)
    assert {r["backend"] for r in rows} == {"explicit", "pybullet"}
    assert all(r["drone_steps_per_s"] > 0 for r in rows)


def test_bench_main_passes_its_argv_to_the_mppi_benchmark(monkeypatch):
    got = []
    monkeypatch.setattr(bench_mppi, "main", lambda argv: got.append(argv) or 0)
    monkeypatch.setattr("sys.argv", ["python", "sim", "--ignored"])
    assert bench.main(["mppi", "--repeats", "3", "--quick"]) == 0
    assert got == [["--repeats", "3", "--quick"]]


def test_faster_peer_skips_untimed_rows():
    df = pd.DataFrame({"impl": ["pytorch_mppi", "pytorch_mppi-compiled", "pytorch_mppi", "pytorch_mppi-compiled"],
                       "model": ["a"] * 4, "K": [8, 8, 16, 16], "T": [2] * 4, "episodes": [1] * 4,
                       "ms_per_step": [3.0, 2.0, 5.0, float("nan")]})
    assert bench_mppi.faster_peer(df) == {("a", 8, 2, 1): ("pytorch_mppi-compiled", 2.0),
                                          ("a", 16, 2, 1): ("pytorch_mppi", 5.0)}


def test_bench_main_passes_its_argv_to_the_executor_benchmark(monkeypatch):
    from quadmppi.bench import executor as bench_executor

    got = []
    monkeypatch.setattr(bench_executor, "main", lambda argv: got.append(argv) or 0)
    assert bench.main(["executor", "--episodes", "2"]) == 0
    assert got == [["--episodes", "2"]]


def test_side_by_side_timing_calls_each_implementation_once_per_round_in_turn():
    order = []
    calls = {"a": lambda: order.append("a"), "b": lambda: order.append("b")}
    timed = bench_mppi._time_side_by_side(calls, repeats=4, warmup=1)
    assert order == ["a", "b"] + ["a", "b"] * 4  # warm-up, then 4 interleaved rounds
    assert {k: n for k, (_, n) in timed.items()} == {"a": 4, "b": 4}


def test_our_compiled_step_fuses_a_divisor_of_the_horizon_for_one_episode_on_cpu():
    cpu = torch.device("cpu")
    assert bench_mppi.ours_chunk(cpu, 30, 1, None) == 10
    assert bench_mppi.ours_chunk(cpu, 16, 1, None) == 8  # the largest divisor ≤ 10: one graph for the horizon
    assert bench_mppi.ours_chunk(cpu, 7, 1, None) == 7
    assert bench_mppi.ours_chunk(cpu, 30, 32, None) is None  # batches: the library's default
    assert bench_mppi.ours_chunk(torch.device("cuda"), 30, 1, None) is None
    assert bench_mppi.ours_chunk(cpu, 30, 1, 3) == 3
    with pytest.raises(ConfigError, match="chunk=0 must be None or an integer ≥ 1"):
        bench_mppi.bench(chunk=0)


@pytest.mark.slow
def test_the_benchmark_records_the_chunk_of_our_compiled_rows(tmp_path):
    df = bench_mppi.bench(models=("analytical",), kt=((16, 4),), episodes=(1,), repeats=2, peers=("pytorch_mppi",))
    ours = df[df.impl == "quadmppi-compiled"]
    assert ours.chunk.tolist() == [4] and df[df.impl != "quadmppi-compiled"].chunk.isna().all()
