"""Load a script of ``experiments/`` as a module (tests of the command-line front ends)."""
import importlib.util
import pathlib

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


def load_script(name: str):
    """The module ``experiments/<name>.py``, executed once per call (scripts import only the package)."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
