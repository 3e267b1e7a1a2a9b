"""The benchmark scripts run and write their documented columns (no assertion on timings)."""

from quadmppi.bench import mppi as bench_mppi
from quadmppi.bench import sim as bench


def test_mppi_benchmark_writes_the_design_columns(tmp_path):
    out = tmp_path / "bench.csv"
    df = bench_mppi.bench(models=("analytical", "mlp-paper"), kt=((16, 4),), episodes=(1, 2), repeats=2,
                          compile_ours=False, out=out)
    for col in ("impl", "model", "K", "T", "episodes", "device", "ms_per_step", "ms_per_episode"):
        assert col in df.columns
    assert set(df.impl) == {"quadmppi", "pytorch_mppi"}
    assert out.exists()
    ours = df[df.impl == "quadmppi"]
    assert ours.peer_over_ours.notna().all() and (ours.ms_per_step > 0).all()
    assert df[df.model == "mlp-paper"].mlp_gflops.notna().all()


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
