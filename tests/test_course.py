"""The "Try it" checks of :mod:`dg3dlab.course` against the instructors' solutions in
``notebooks/solutions/``: every solution passes its check, None and plausible wrong answers fail
with a message that says what was expected, and no check raises on garbage.

The flow checks run on an untrained smoke-sized VAE and refiner (the refiner's zero-initialised
output layers drawn from a seeded generator, so that it moves): what is checked is that a check and
its solution agree on any model, not what a trained one does — training would cost minutes. The
decode check uses the shipped classroom VAE, which describes a real surface.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from dg3dlab import course
from dg3dlab.data.samples import default_vae_checkpoint
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
from dg3dlab.refiner.model import build_refiner
from dg3dlab.refiner.toy import ToyConfig
from dg3dlab.vae.model import build_vae
from dg3dlab.vae.train import build_vae_from_checkpoint

SOLUTIONS = Path(__file__).resolve().parents[1] / "notebooks" / "solutions"
NOTEBOOKS = ("00", "01", "02", "03", "04", "05", "06", "07")


def _solutions(notebook: str):
    path = SOLUTIONS / f"{notebook}_solutions.py"
    spec = importlib.util.spec_from_file_location(f"dg3dlab_solutions_{notebook}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MODULES = {nb: _solutions(nb) for nb in NOTEBOOKS}
CASES = [(nb, name) for nb, module in MODULES.items() for name in module.CHECKS]

# Words the refusal of None must contain: it says what kind of answer was expected.
EXPECTED = {
    "check_00_euler_steps": "Euler steps", "check_01_bottom_view": '"without"',
    "check_01_taubin_iterations": "Taubin iterations", "check_02_resolution_curve": "{resolution: CD-L1}",
    "check_03_ot_cost": "{M: seconds}", "check_03_sort_by_x": '"morton"',
    "check_04_shuffled_pairs": "straightness", "check_05_step_convergence": "step counts",
    "check_05_flipped_prompt": "‖v(flipped)", "check_06_ttest": "p-value",
    "check_06_min_difference": "difference of means", "check_07_broken_file": '"exit_code"',
}

# Plausible wrong answers, made from the right one.
WRONG = {
    "check_00_euler_steps": lambda a: [a + 6] + ([a - 2] if a > 2 else []),
    "check_01_bottom_view": lambda a: [{"without": a["with"], "with": a["without"]}],
    "check_01_taubin_iterations": lambda a: [2 * a, max(1, a // 2)],
    "check_02_resolution_curve": lambda a: [{r: 1.5 * v for r, v in a.items()}],
    "check_03_ot_cost": lambda a: [{m: 1e-3 * m / min(a) for m in a}, {m: 1e-3 * (m / min(a)) ** 5 for m in a},
                                   {m: t for m, t in list(a.items())[:2]}],
    "check_03_sort_by_x": lambda a: [{"x": a["morton"], "morton": a["x"]}],
    "check_04_shuffled_pairs": lambda a: [0.99],
    "check_05_step_convergence": lambda a: [{k: v + 0.2 for k, v in a.items()}],
    "check_05_flipped_prompt": lambda a: [2 * a + 0.01],
    "check_06_ttest": lambda a: [1 - a, 0.5],
    "check_06_min_difference": lambda a: [2 * a, a / 2],
    "check_07_broken_file": lambda a: [{**a, "exit_code": 0},
                                       {**a, "message": "Traceback (most recent call last):\n" + a["message"]},
                                       {**a, "message": "error"}],
}


@pytest.fixture(scope="module")
def models():
    """The shipped classroom VAE (what notebook 02 decodes), and for the flow checks an untrained
    smoke-sized VAE with a smoke-sized refiner whose zero-initialised output layers are random."""
    classroom, _ = build_vae_from_checkpoint(default_vae_checkpoint())
    with torch.random.fork_rng():   # the same untrained weights every run, the global stream untouched
        torch.manual_seed(0)
        vae = build_vae("smoke").eval()
        refiner = build_refiner("smoke", FLOW_TRAIN_PRESETS["smoke"], vae.config.latent_channels,
                                vae.config.n_tokens).eval()
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for weight in (refiner.dit.out.weight, refiner.dit.out_modulation.weight):
            weight.copy_(0.05 * torch.randn(weight.shape, generator=g))
    return SimpleNamespace(vae=classroom), SimpleNamespace(vae=vae, refiner=refiner)


@pytest.fixture(scope="module")
def inputs(models, tmp_path_factory):
    """Each notebook's inputs, made once, at test sizes."""
    made, (classroom, flow) = {}, models

    def get(notebook: str) -> dict:
        if notebook not in made:
            setup = MODULES[notebook].setup
            made[notebook] = {
                "00": lambda: setup(flow, n_points=4096),
                "01": lambda: setup(smoke=True, n_points=5_000),
                "02": lambda: setup(classroom, n_points=2_000, resolutions=(12, 16, 20)),
                "03": lambda: setup(smoke=True),
                "04": lambda: setup(smoke=True) | {"config": ToyConfig(steps=150, shuffle_pairs=True)},
                "05": lambda: setup(flow, n_points=4096),
                "06": setup,
                "07": lambda: setup(tmp_path_factory.mktemp("broken")),
            }[notebook]()
        return made[notebook]
    return get


def _run(notebook: str, name: str, answer, inp: dict) -> course.CheckResult:
    keys = MODULES[notebook].CHECKS[name][1]
    result = getattr(course, name)(answer, **{k: inp[k] for k in keys})
    assert isinstance(result, course.CheckResult) and "\n" not in str(result)
    return result


@pytest.mark.parametrize("notebook, name", CASES, ids=[name for _, name in CASES])
def test_the_solution_passes_and_wrong_answers_fail(notebook, name, inputs):
    inp = inputs(notebook)
    answer = MODULES[notebook].CHECKS[name][0](inp)
    result = _run(notebook, name, answer, inp)
    assert result and str(result).startswith("✓ "), str(result)

    refused = _run(notebook, name, None, inp)
    assert not refused and str(refused).startswith("✗ "), str(refused)
    assert "expected" in refused.message and "got None" in refused.message, refused.message
    assert EXPECTED[name] in refused.message, refused.message

    for wrong in WRONG[name](answer):
        result = _run(notebook, name, wrong, inp)
        assert not result and result.message, (wrong, str(result))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_no_check_raises_on_garbage(name):
    for garbage in ("three", [1, 2], {}, {"a": 1}, float("nan"), -1, object(), b"\x00", True):
        result = getattr(course, name)(garbage)
        assert isinstance(result, course.CheckResult) and not result, (garbage, str(result))
        assert result.message and "\n" not in result.message


def test_every_check_has_a_solution_a_refusal_and_wrong_answers():
    checks = {n for n in vars(course) if n.startswith("check_")}
    assert checks == {name for _, name in CASES} == set(EXPECTED) == set(WRONG)
    assert all(getattr(course, n).__doc__.startswith("Checks") for n in checks)


def test_check_result_prints_one_line_and_is_true_only_when_passed():
    ok, bad = course.CheckResult(True, "fine", "03.3 OT cost"), course.CheckResult(False, "no", "03.3 OT cost")
    assert str(ok) == "✓ 03.3 OT cost: fine" and str(bad) == "✗ 03.3 OT cost: no"
    assert ok and not bad
    assert (str(course.check_03_ot_cost(None))
            == "✗ 03.3 OT cost: expected a dict {M: seconds} with at least 3 sizes, got None")


def test_a_missing_summary_says_where_to_point_instead_of_raising(tmp_path):
    result = course.check_06_ttest(0.01, summary=tmp_path / "missing.json")
    assert not result and "missing.json" in result.message and "pass summary=" in result.message
    for check in (course.check_06_ttest, course.check_06_min_difference):   # no default in the repo tree
        result = check(0.01)
        assert not result and "no ablation summary given" in result.message and "pass summary=" in result.message


def test_a_check_reports_an_error_of_its_own_inputs_instead_of_raising(tmp_path):
    (tmp_path / "broken.json").write_text("{not json")
    result = course.check_06_ttest(0.01, summary=tmp_path / "broken.json")
    assert not result and "could not run" in result.message
