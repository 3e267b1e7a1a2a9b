"""What bounds the one-drone MPPI step (the benchmark's 4x / 6 ms targets)?

Times each part of one step (noise, rollout, cost, update) beside the faster peer. Needs no datasets or models.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Time the parts of the step."""
    import statistics
    import time

    import torch

    from quadmppi.bench.mppi import CRASH_COST, Q_PRESET, TERMINAL_WEIGHT, make_model, matmul_gflops, peer_mppi
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.control.quad import quad_mppi
    from quadmppi.core.params import cf2x
    from quadmppi.core.threads import configure_threads

    K, T, CHUNK = 1024, 30, 10

    def main(name: str) -> None:
        """Time the parts side by side and print them, the ratio and the bound."""
        configure_threads(reproducible=False)
        torch.set_flush_denormal(True)
        p = cf2x()
        model = make_model(name, torch.device("cpu")).for_inference()
        cfg = MPPIConfig(K=K, T=T, ess=None, lam=1.0, sigma=0.05)
        ctrl = quad_mppi(
            model,
            cfg,
            q=Q_PRESET,
            params=p,
            crash_cost=CRASH_COST,
            terminal_weight=TERMINAL_WEIGHT,
            n_episodes=1,
            device="cpu",
            compile=True,
            chunk=CHUNK,
        )
        x0 = torch.zeros(1, 13)
        x0[:, 2], x0[:, 6] = 1.0, 1.0
        ref = torch.tensor([0, 0, 1.0] + [0.0] * 9).expand(1, T, 12).contiguous()

        def rollout_chunk(s: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
            for _ in range(CHUNK):
                s = model.step_soa(s, u)
            return s

        dyn = torch.compile(rollout_chunk)
        s = [torch.zeros(1, K) for _ in range(13)]
        s[2], s[6] = s[2] + 1, s[6] + 1
        u = [torch.full((1, K), p.hover_rpm) for _ in range(4)]

        # the faster peer as the benchmark builds it: pytorch_mppi 0.9.1 with its own compile()
        peer = peer_mppi(model, K, T, 1, "cpu", compiled=True)
        with torch.inference_mode():
            v = torch.clamp(ctrl.U[..., None] + ctrl.sample_noise(), 0.0, p.max_rpm)
            calls = {
                "pytorch_mppi-compiled command": lambda: peer(x0),
                "our command": lambda: ctrl.command(x0, ref),
                "  noise": ctrl.sample_noise,
                "  rollout_costs (3 compiled calls)": lambda: ctrl.rollout_costs(x0, v, ref),
                "    model rollout only (3 x 10 steps)": lambda: [dyn(s, u) for _ in range(T // CHUNK)],
            }
            for fn in calls.values():
                for _ in range(10):
                    fn()
            times: dict[str, list[float]] = {k: [] for k in calls}
            for _ in range(60):
                for k, fn in calls.items():
                    t0 = time.perf_counter()
                    fn()
                    times[k].append(time.perf_counter() - t0)
        ms = {k: 1000 * statistics.median(v) for k, v in times.items()}
        for k, v in ms.items():
            print(f"{k:36s} {v:7.3f} ms")
        peer_ms = ms["pytorch_mppi-compiled command"]
        floor = ms["    model rollout only (3 x 10 steps)"] + ms["  noise"]
        print(
            f"{name}: peer / ours {peer_ms / ms['our command']:.2f}; 4x needs ours <= {peer_ms / 4:.3f} ms; the "
            f"model's rollout and the noise alone take {floor:.3f} ms (machine: float32 1024² product "
            f"{matmul_gflops('cpu'):.0f} GFLOP/s)"
        )

    main(args.model)


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.step_floor.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "model",
        nargs="?",
        default="analytical",
        choices=("analytical", "mlp-paper"),
        help="the benchmark's model (default: %(default)s)",
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
