"""Issue 13 ablation: is it the *estimated* drone in the identified base that flies, or a base with motors at all?

``realistic_identified.py``'s network (`MLPConfig(identified=True)`) differs from the library estimate's in two ways:
its base has first-order motors, a latency, drag and ground effect, and that base takes the drone from the online
estimate ĉ. Here the same base is fed the family's prior mean (the training drones' average τ_m, latency, factors and
wind) instead of ĉ, while the network still sees ĉ and log P as inputs (``PriorBase``); same recipe and seed. Flown
on the 32 selection tasks (seed 777, sim-seed-2 drones), paired with the committed rows of the identified network
and the library estimate (``realistic_identified_select.csv``, ``realistic_estimate_library_select.csv``); the
evaluation set is not flown (a diagnostic). Run: ``.venv/bin/python docs/measurements/realistic_identified_ablation.py
[work_dir]`` (output in realistic_identified_ablation.txt).
"""
import sys
from pathlib import Path

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_estimate_library as lib  # noqa: E402
import realistic_identified as ident  # noqa: E402
import realistic_told_drone as told  # noqa: E402

from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning import training  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402
from quadmppi.models.estimate import DRAWS  # noqa: E402
from quadmppi.models.learned import MLPResidual  # noqa: E402

NAME = "identified-prior"
HERE = Path(__file__).parent
log = told.log


class PriorBase(MLPResidual):
    """The identified base fed the family's prior mean instead of the estimate ĉ (the network still sees ĉ)."""

    def _identified_step(self, s: list[torch.Tensor], u: list[torch.Tensor], extra: list[torch.Tensor] | None
                         ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """``MLPResidual._identified_step`` with ĉ replaced by ``phi.prior_mean``."""
        c, prior = len(DRAWS), self.phi.prior_mean
        s = list(s[:len(s) - 2 * c]) + [torch.zeros_like(s[0]) + prior[i] for i in range(c)] + list(s[len(s) - c:])
        return super()._identified_step(s, u, extra)


def main() -> None:
    """Train (or load) the prior-base network and fly the selection tasks."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{told.PH}.parquet")
    ck = work / "models" / f"{told.PH}-{NAME}.state.pt"
    net = PriorBase(ident.CFG)
    if ck.exists():
        net.load_state_dict(torch.load(ck))
    else:
        torch.manual_seed(lib.TCFG.seed)
        net, hist = training.train_model("mlp-residual", ds, lib.TCFG, ident.CFG, progress=False, model=net)
        torch.save(net.state_dict(), ck)
        log(f"trained ({len(hist)} rows)")
    net.eval()
    pe = prediction_error(net, ds.split("test"))
    log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (identified: "
        "{0.1: 0.0005, 0.25: 0.0032, 0.5: 0.0181, 1.0: 0.1444})")
    new = told.fly_many([(net, NAME, lib.SELECT_N, lib.SELECT_SEED, lib.SELECT_SIM_SEED,
                          work / "realistic_identified_prior_select.parquet", False)])[0]
    old = pd.concat([pd.read_csv(HERE / "realistic_identified_select.csv"),
                     pd.read_csv(HERE / "realistic_estimate_library_select.csv").query("model == 'estimate'")])
    sel = pd.concat([old, new], ignore_index=True)
    log("selection tasks:\n" + sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean().round(4).to_string())
    print("crashes:", {m: g.episode[g.crashed].tolist() for m, g in sel.groupby("model")})
    for a in ("identified", "estimate"):
        print(f"{NAME} / {a}: pos {told.ratio(sel, a, NAME)}  rot {told.ratio(sel, a, NAME, 'rot_err')}")
    log("done")


if __name__ == "__main__":
    main()
