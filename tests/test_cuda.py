"""The CUDA path: what can be checked without a GPU here, and the GPU checks where one is present."""

import pytest
import torch
from test_mppi import DoubleIntegrator, PositionCost  # tests/ is on sys.path (pytest, rootdir conftest)

from quadmppi.bench.mppi import GRIDS
from quadmppi.control.mppi import CUDA_CHUNK, MPPI, MPPIConfig, compile_options
from quadmppi.control.quad import quad_mppi
from quadmppi.models import AnalyticalModel

HAS_CUDA = torch.cuda.is_available()
NO_GPU = "no CUDA GPU on this machine: the CUDA-graph MPPI path is not exercised (only its CPU-side checks)"


def test_compile_options_per_device():
    # CPU: Inductor's default mode, one horizon step per compiled call unless asked
    assert compile_options("cpu", 30) == ({}, 1)
    assert compile_options(torch.device("cpu"), 30, chunk=5) == ({}, 5)
    # CUDA: CUDA graphs (reduce-overhead), CUDA_CHUNK steps per graph, capped at T
    assert CUDA_CHUNK == 10
    assert compile_options("cuda", 30) == ({"mode": "reduce-overhead"}, 10)
    assert compile_options("cuda:1", 50, chunk=25) == ({"mode": "reduce-overhead"}, 25)
    assert compile_options("cuda", 6) == ({"mode": "reduce-overhead"}, 6)


def test_cpu_mppi_records_its_compile_mode():
    cost = PositionCost()
    eager = MPPI(DoubleIntegrator(), cost, MPPIConfig(K=8, T=5, ess=None), -1.0, 1.0, [0.0], noise_scale=1.0)
    assert (eager.compile_mode, eager.chunk) == (None, 1)
    fused = MPPI(DoubleIntegrator(), cost, MPPIConfig(K=8, T=5, ess=None), -1.0, 1.0, [0.0], noise_scale=1.0,
                 compile=True)
    assert (fused.compile_mode, fused.chunk) == ("default", 1)


def test_the_cuda_options_also_run_on_cpu(monkeypatch):
    """The CUDA configuration (reduce-overhead, several steps per compiled call) gives the eager numbers.

    On CPU PyTorch skips the CUDA graphs, so this checks the chunked compiled rollout that CUDA captures.
    """
    import quadmppi.control.mppi as mppi_mod

    monkeypatch.setattr(mppi_mod, "compile_options", lambda device, T, chunk=None: ({"mode": "reduce-overhead"}, T))
    cfg, cost = MPPIConfig(K=64, T=4, sigma=0.5, ess=10.0), PositionCost()
    x, ref = torch.zeros(2, 2), torch.ones(2, 4, 1)
    eager = MPPI(DoubleIntegrator(), cost, cfg, -2.0, 2.0, [0.0], n_episodes=2, noise_scale=1.0)
    graph = MPPI(DoubleIntegrator(), cost, cfg, -2.0, 2.0, [0.0], n_episodes=2, noise_scale=1.0, compile=True)
    assert (graph.compile_mode, graph.chunk) == ("reduce-overhead", 4)
    for _ in range(3):
        torch.testing.assert_close(torch.as_tensor(graph.command(x, ref)), torch.as_tensor(eager.command(x, ref)),
                                   rtol=1e-5, atol=1e-5)


def test_the_gpu_benchmark_grid_is_the_issues():
    kt, episodes, _, max_samples = GRIDS["cuda"]
    assert sorted(kt) == sorted((k, t) for k in (1024, 4096, 16384, 65536) for t in (30, 50))
    assert episodes == (1, 100) and max_samples >= 100 * 16384


@pytest.mark.skipif(not HAS_CUDA, reason=NO_GPU)
def test_cuda_mppi_is_graph_captured_and_matches_eager():
    model = AnalyticalModel(device="cuda")
    cfg = MPPIConfig(K=1024, T=30, sigma=0.05, ess=None)
    x = torch.zeros(2, 13, device="cuda")
    x[:, 2], x[:, 6] = 1.0, 1.0
    ref = torch.zeros(2, 30, 12, device="cuda")
    ref[..., 2] = 1.0
    graph = quad_mppi(model, cfg, n_episodes=2, device="cuda", compile=True)
    eager = quad_mppi(model, cfg, n_episodes=2, device="cuda")
    assert (graph.compile_mode, graph.chunk) == ("reduce-overhead", CUDA_CHUNK)
    assert graph.sample_noise().device.type == "cuda"  # the noise is drawn on the device
    graph.reset()
    for _ in range(3):
        torch.testing.assert_close(torch.as_tensor(graph.command(x, ref)), torch.as_tensor(eager.command(x, ref)),
                                   rtol=1e-3, atol=1.0)  # RPM; float32 reductions differ between kernels
