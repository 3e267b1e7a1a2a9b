"""The library installs without its extras: simulators, models, MPPI, the PID and training import with none of them."""

import subprocess
import sys

EXTRAS = ("papermill", "nbconvert", "jupyterlab", "ipykernel", "IPython", "ray", "optuna", "playwright", "pytorch_mppi",
          "pytest")
"""Top-level packages of the optional extras (pyproject.toml: report, ray, browser, bench, dev)."""
CORE = ("quadmppi.sim", "quadmppi.models", "quadmppi.control.quad", "quadmppi.control.pid",
        "quadmppi.evaluation.runner", "quadmppi.learning.training", "quadmppi.learning.checkpoints",
        "quadmppi.data.dataset", "quadmppi.real.study")
"""What a user of the library alone imports."""


def test_the_core_imports_with_every_extra_missing():
    blocker = ("import sys\n"
               f"for name in {EXTRAS!r}:\n"
               "    sys.modules[name] = None  # an import of it raises ImportError, as if not installed\n"
               f"for mod in {CORE!r}:\n"
               "    __import__(mod)\n"
               "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", blocker], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_the_blocker_would_catch_an_extra():
    res = subprocess.run([sys.executable, "-c", "import sys; sys.modules['papermill'] = None; import papermill"],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "ModuleNotFoundError: import of papermill halted" in res.stderr
