"""The module names of dg3dlab 0.1 still import, with a DeprecationWarning, and give the very
objects of their new homes."""

import importlib
import subprocess
import sys
import warnings

import pytest

from dg3dlab._compat import OLD_NAMES


@pytest.mark.parametrize("old", [n for n, homes in OLD_NAMES.items() if homes])
def test_an_old_module_name_gives_the_new_objects(old):
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        alias = importlib.import_module(old)
    assert any(issubclass(w.category, DeprecationWarning) and old in str(w.message) for w in caught)
    for home in OLD_NAMES[old]:
        new = importlib.import_module(home)
        public = [k for k in vars(new) if not k.startswith("_")]
        assert public, home
        for k in public:
            assert getattr(alias, k) is getattr(new, k), f"{old}.{k}"


def test_old_imports_written_against_0_1_still_run():
    code = ("from dg3dlab.train import train_vae, vae_presets, TrainingRun\n"
            "from dg3dlab.refine import refine_mesh, RefineSettings, evaluate_flow\n"
            "from dg3dlab.refiner import Refiner, train_flow, FlowTrainConfig\n"
            "from dg3dlab.models.vae import VecSetVAE, VAEConfig\n"
            "import dg3dlab.flow as flow\n"
            "from dg3dlab.vae.train import train_vae as new\n"
            "assert train_vae is new and flow.euler is not None\n")
    run = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code],
                         capture_output=True, text=True)
    assert run.returncode != 0 and "DeprecationWarning" in run.stderr   # warns …
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr                               # … and works


def test_the_finder_answers_only_old_names():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("dg3dlab.no_such_module")
