import json
import subprocess
import sys

import pytest
import trimesh

from dg3dlab.cli import main
from dg3dlab.geometry.io import load_mesh, save_mesh


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "dg3dlab.cli", *map(str, args)],
                          capture_output=True, text=True)


def test_every_bad_input_gives_one_line_exit_2_and_no_output(bad_meshes, tmp_path, capsys):
    for name, (path, _expected) in bad_meshes.items():
        out = tmp_path / f"{name}_out.ply"
        code = main(["degrade", str(path), "-o", str(out)])
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 2, name
        assert len(lines) == 1 and lines[0].startswith("dg3dlab: error: "), (name, captured.err)
        assert not out.exists(), name
    assert not any(tmp_path.iterdir())  # no temp files either


@pytest.mark.parametrize("case", ["png_renamed", "truncated_ply", "missing"])
def test_bad_input_in_a_real_process_has_no_traceback(bad_meshes, tmp_path, case):
    path, _ = bad_meshes[case]
    r = run_cli("degrade", path, "-o", tmp_path / "out.obj")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.obj").exists()


def test_degrade_writes_result_in_the_input_frame(tmp_path):
    mesh = trimesh.creation.icosphere(3, radius=20.0).apply_translation([100, -50, 7])
    src = save_mesh(mesh, tmp_path / "big ball.STL")
    dst = tmp_path / "coarse.obj"
    r = run_cli("degrade", src, "-o", dst, "--method", "lowres")
    assert r.returncode == 0, r.stderr
    out = load_mesh(dst)
    assert abs(out.bounds.mean(0) - [100, -50, 7]).max() < 1.0   # same place
    assert abs((out.bounds[1] - out.bounds[0]).max() - 40) < 2.0  # same size


def test_compare_json(tmp_path, capsys):
    a = save_mesh(trimesh.creation.icosphere(4, radius=0.3), tmp_path / "a.ply")
    assert main(["compare", str(a), str(a), "--json", "--points", "20000"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["iou"] > 0.99 and m["fscore"] > 0.99


def test_usage_errors_exit_nonzero_without_traceback():
    r = run_cli("pairs", "--n", "0", "--out", "x")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "positive" in r.stderr


def test_pairs_command_makes_and_reuses(tmp_path, capsys):
    out = tmp_path / "pairs"
    args = ["pairs", "--n", "2", "--seed", "4", "--out", str(out), "--preset", "smoke", "--quiet"]
    assert main(args) == 0
    assert "2 made, 0 reused" in capsys.readouterr().out
    assert main(args) == 0
    assert "0 made, 2 reused" in capsys.readouterr().out
    assert json.loads((out / "manifest.json").read_text())["seed"] == 4


def test_info_reports_backends(capsys):
    assert main(["info"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["mesh_distance"].startswith("libigl") and isinstance(info["egl"], bool)
    assert info["torch"].startswith("2.13")


def test_curation_table_writes_json_and_markdown(tmp_path):
    from dg3dlab.data.report import degradation_table, write_table

    rows = degradation_table(per_family=1, preset="smoke", degradations=("sparse_view", "taubin"),
                             families=("gear",), n_points=5000, progress=False)
    assert [(r.degradation, r.family) for r in rows] == [
        ("sparse_view", "gear"), ("taubin", "gear"), ("sparse_view", "mean"), ("taubin", "mean")]
    assert rows[0].fscore < rows[1].fscore      # the reconstruction imitation is the harsher one
    paths = write_table(rows, tmp_path)
    assert json.loads(open(paths["json"]).read())[0]["family"] == "gear"
    assert "| sparse_view | **mean** |" in open(paths["md"]).read()


def test_manifest_commit_is_read_when_a_command_starts(monkeypatch):
    """A run that outlives a commit records the commit it started from (cached at start)."""
    from dg3dlab.core import provenance as _provenance

    _provenance.git_commit.cache_clear()
    calls = []
    monkeypatch.setattr(_provenance.subprocess, "run",
                        lambda *a, **k: calls.append(1) or type("R", (), {"stdout": f"c{len(calls)}\n"})())
    first = _provenance.git_commit()
    assert first == "c1" and _provenance.git_commit() == "c1" and len(calls) == 1
    _provenance.git_commit.cache_clear()


def test_train_vae_refuses_a_non_positive_learning_rate(capsys):
    for bad in ("0", "-1e-3", "nan"):
        with pytest.raises(SystemExit) as exit_info:
            main(["train-vae", "--preset", "smoke", "--out", "x.pt", f"--lr={bad}"])
        assert exit_info.value.code == 2
        assert "must be a positive number" in capsys.readouterr().err


def test_train_vae_n_pairs_reads_that_many_pairs_of_the_folder(smoke_pairs, tmp_path):
    """--n-pairs N: the pairs with index < N (4 of the 6 are training pairs; the preset reads 8)."""
    from dg3dlab.core.checkpoint import load_checkpoint

    out = tmp_path / "vae.pt"
    assert main(["train-vae", "--preset", "smoke", "--steps", "1", "--n-pairs", "5",
                 "--data", str(smoke_pairs), "--out", str(out), "--quiet"]) == 0
    payload = load_checkpoint(out, "vae")
    manifest = json.loads(smoke_pairs.joinpath("manifest.json").read_text())
    expected = sum(i < 5 for i in manifest["split"]["train"])
    assert payload["train_config"]["n_pairs"] == 5 and payload["data"]["n_train"] == expected


def test_train_vae_batch_size_overrides_the_preset(smoke_pairs, tmp_path):
    """--batch-size N trains on N shapes a step: recorded in the checkpoint's training config
    and in the manifest (the smoke preset's own is 4)."""
    from dg3dlab.core.checkpoint import load_checkpoint

    out = tmp_path / "vae.pt"
    code = main(["train-vae", "--preset", "smoke", "--steps", "2", "--batch-size", "2",
                 "--data", str(smoke_pairs), "--out", str(out), "--quiet"])
    assert code == 0
    assert load_checkpoint(out, "vae")["train_config"]["batch_size"] == 2
    manifest = json.loads(out.with_name("vae.manifest.json").read_text())
    assert manifest["batch_size"] == 2 and "--batch-size 2" in manifest["command"]


def test_train_vae_decoder_window_needs_a_local_decoder(smoke_pairs, tmp_path, capsys):
    """--decoder-window on the smoke preset (a global decoder) is one line and exit 2, before any
    training; on a local preset it sets VAEConfig.decoder_window."""
    from dg3dlab.vae.config import vae_presets

    code = main(["train-vae", "--preset", "smoke", "--steps", "2", "--decoder-window",
                 "--data", str(smoke_pairs), "--out", str(tmp_path / "vae.pt"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "local decoder" in err[0]
    assert not (tmp_path / "vae.pt").exists()
    model, _ = vae_presets("classroom", decoder_window=True)
    assert model.decoder_window and not vae_presets("classroom")[0].decoder_window


@pytest.mark.parametrize("start", ["missing", "garbage", "a refiner"])
def test_train_vae_refuses_an_unusable_init_at_once(tmp_path, capsys, start):
    """--init that is absent, not a checkpoint, or a checkpoint of another kind: exit 2 with one
    line, before any pair is generated or anything written."""
    from dg3dlab.data.samples import default_refiner_checkpoint

    path = {"missing": tmp_path / "none.pt", "garbage": tmp_path / "garbage.pt",
            "a refiner": default_refiner_checkpoint()}[start]
    if start == "garbage":
        path.write_bytes(b"\x00not a checkpoint" * 10)
    out = tmp_path / "out" / "vae.pt"
    code = main(["train-vae", "--preset", "smoke", "--init", str(path), "--out", str(out),
                 "--data", str(tmp_path / "pairs"), "--quiet"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("dg3dlab: error: ") and str(path) in lines[0]
    assert not (tmp_path / "pairs").exists() and not out.parent.exists()


@pytest.mark.parametrize("argv, message", [
    (["refine", "in.ply", "-o", "out.ply", "--noise-level", "-3"], "the noise level is an integer in 0 .. 1000"),
    (["refine", "in.ply", "-o", "out.ply", "--noise-level", "1001"], "the noise level is an integer in 0 .. 1000"),
    (["refine", "in.ply", "-o", "out.ply", "--noise-aug", "1001"], "the noise level is an integer in 0 .. 1000"),
    (["ablate", "--out", "o", "--noise-level", "1001"], "the noise level is an integer in 0 .. 1000"),
    (["refine", "in.ply", "-o", "out.ply", "--guidance", "nan"], "must be a finite number"),
    (["refine", "in.ply", "-o", "out.ply", "--cfg", "nan"], "must be a finite number"),
    (["ablate", "--out", "o", "--guidance", "0"], "must be a positive number"),
    (["refine", "in.ply", "-o", "out.ply", "--resolution", "2"], "at least 8 points a side"),
    (["refine", "in.ply", "-o", "out.ply", "--seed", "-1"], "a seed must be in 0 .. 2**32 - 1"),
    (["eval-vae", "--narrow-band", "-0.03"], "must be a positive number"),
    (["eval-vae", "--narrow-band", "nan"], "must be a positive number"),
    (["eval-vae", "--encodings", "0"], "must be a positive integer"),
    (["eval-vae", "--level", "nan"], "must be a finite number"),
    (["train-flow", "--out", "x.pt", "--steps", "-4"], "must be 0 or a positive integer"),
    (["pairs", "--n", "3", "--out", "x", "--seed", "4294967296"], "a seed must be in 0 .. 2**32 - 1"),
    (["eval-vae", "--preview", "look.jpg"], "does not end in .png"),
    (["refine", "in.ply", "-o", "out.ply", "--preview", "preview"], "does not end in .png"),
    (["bench", "--plot", "bench.svg"], "does not end in .png"),
    (["refine", "in.ply", "-o", "out.ply", "--device", "banana"], "unknown device 'banana'"),
    (["train-vae", "--out", "v.pt", "--device", "mps"], "dg3dlab runs on cpu or cuda"),
    (["refine", "in.ply", "-o", "a_file/out.ply"], "a_file is a file, not a folder"),
    (["refine", "in.ply", "-o", "a_folder"], "a_folder is a folder; give a file name"),
    (["refine", "in.ply", "--output", "a_folder"], "a_folder is a folder; give a file name"),
    (["refine", "in.ply"], "one of the arguments -o/--out is required"),
    (["calibrate-ood", "--out", "o", "--install", "refiner.json"], "a calibration is a *.ood.json file"),
    (["refine", "in.ply", "-o", "out.ply", "--preview", "a_file/p.png"], "a_file is a file, not a folder"),
    (["pairs", "--n", "1", "--out", "a_file"], "a_file is a file, not a folder"),
    (["pairs", "--n", "1", "--out", "o", "--composed-share", "1.5"], "must be a share between 0 and 1"),
    (["pairs", "--n", "1", "--out", "o", "--composed-share", "nan"], "must be a share between 0 and 1"),
    (["bench", "--markdown", "a_folder"], "a_folder is a folder"),
])
def test_out_of_range_options_are_refused_before_any_work(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("in the way")
    (tmp_path / "a_folder").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "a_folder"]   # nothing written
    assert list((tmp_path / "a_folder").iterdir()) == []


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="this machine has CUDA")
def test_cuda_on_a_machine_without_it_is_refused_at_once(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["eval-vae", "--device", "cuda"])   # used to read as a damaged shipped checkpoint
    assert exit_info.value.code == 2
    assert "CUDA is not available here" in capsys.readouterr().err


def test_a_data_folder_without_pairs_is_refused_not_filled(tmp_path, capsys):
    """--data names pairs to use: a typo (or a file, or a broken manifest) is one line, exit 2,
    and no pair is made there (it used to start making all 86 held-out pairs)."""
    (tmp_path / "file").write_text("x")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("not json")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text("{}")
    for name, message in (("typo", "no pairs here"), ("file", "is a file, not a pair folder"),
                          ("broken", "not a pair manifest (JSONDecodeError)"),
                          ("other", "not a pair manifest (no pair count")):
        assert main(["eval-vae", "--data", str(tmp_path / name), "--max-shapes", "1", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (name, err)
    assert not (tmp_path / "typo").exists()
    assert main(["ablate", "--report-only", "--out", str(tmp_path / "typo")]) == 2
    assert "no ablation run here" in capsys.readouterr().err


def test_a_preview_path_that_is_a_folder_is_refused_before_the_evaluation(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pictures.png").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(["eval-vae", "--preview", "pictures.png"])   # would evaluate for minutes first
    assert exit_info.value.code == 2
    assert "pictures.png is a folder" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["pictures.png"]


def test_a_refusing_file_system_gives_one_line(monkeypatch, capsys):
    """main's last net: an OSError (disk full, no permission) is one line and exit 2."""
    from dg3dlab.cli.commands import info

    def full_disk(args):
        raise OSError(28, "No space left on device", "/data/out.ply")

    monkeypatch.setattr(info, "run", full_disk)
    assert main(["info"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dg3dlab: error: No space left on device: /data/out.ply"]


def test_every_option_and_positional_has_help():
    """`dg3dlab COMMAND --help` explains every argument: each sub-command, option and positional
    of the whole parser has a non-empty help text (argparse's own -h aside)."""
    import argparse

    from dg3dlab.cli import build_parser

    def walk(parser, where):
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            name = "/".join(action.option_strings) or action.dest
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help for a in action._choices_actions}
                for command, sub in action.choices.items():
                    yield f"{where} {command}", helps.get(command)
                    yield from walk(sub, f"{where} {command}")
            else:
                yield f"{where} {name}", action.help

    seen = dict(walk(build_parser(), "dg3dlab"))
    assert len(seen) > 100 and "dg3dlab eval-flow --quiet" in seen and "dg3dlab compare pred" in seen
    missing = sorted(k for k, text in seen.items() if not (text and text.strip()))
    assert not missing, f"arguments without help: {missing}"


def test_preset_choices_come_from_the_preset_tables():
    """Each --preset offers exactly the presets its tables define (a new preset needs no CLI edit)."""
    import argparse

    from dg3dlab.cli import build_parser
    from dg3dlab.data.config import PAIR_PRESETS
    from dg3dlab.experiments.ablation import ABLATION_PRESETS
    from dg3dlab.refiner.config import DIT_PRESETS, FLOW_TRAIN_PRESETS
    from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    expected = {"pairs": set(PAIR_PRESETS), "curation-table": set(PAIR_PRESETS),
                "train-vae": set(VAE_TRAIN_PRESETS) & set(VAE_PRESETS),
                "train-flow": set(FLOW_TRAIN_PRESETS) & set(DIT_PRESETS),
                "ablate": set(ABLATION_PRESETS)}
    found = {name: set(a.choices) for name, parser in sub.choices.items() for a in parser._actions
             if "--preset" in a.option_strings}
    assert found == expected


def test_recorded_command_is_the_command_line_or_its_canonical_form():
    """Manifests keep `dg3dlab` + the arguments as given (shell-quoted); eval-vae's record keeps
    its canonical form: the checkpoint and grid always, the other options when they are set."""
    from argparse import Namespace

    from dg3dlab.cli.records import recorded_command

    args = Namespace(command="train-vae", argv=["train-vae", "--out", "a b/v.pt", "--steps", "2"])
    assert recorded_command(args) == "dg3dlab train-vae --out 'a b/v.pt' --steps 2"
    args = Namespace(command="eval-vae", argv=["eval-vae", "--quiet"])
    canonical = recorded_command(args, {"--vae": "v.pt", "--resolution": 64, "--points": 100000,
                                        "--max-shapes": None, "--narrow-band": 0.03,
                                        "--encodings": None, "--level": 0.0})
    assert canonical == "dg3dlab eval-vae --vae v.pt --resolution 64 --points 100000 --narrow-band 0.03"


def _subparsers():
    """command name → its sub-parser."""
    import argparse

    from dg3dlab.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _shown(parser):
    """The actions `--help` shows (argparse's own -h and the hidden aliases left out)."""
    import argparse

    return [a for a in parser._actions
            if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)]


# The spellings chosen for the knobs several commands share: one each, everywhere.
CHOSEN = {"guidance": "--guidance", "noise_level": "--noise-level", "vae": "--vae",
          "refiner": "--refiner", "out": "--out", "device": "--device", "data": "--data",
          "seed": "--seed", "steps": "--steps", "workers": "--workers", "points": "--points",
          "max_shapes": "--max-shapes", "split": "--split", "resolution": "--resolution"}
OLD = {"--cfg": "--guidance", "--noise-aug": "--noise-level", "--ckpt": None, "--output": "--out"}


def test_one_spelling_per_knob_across_every_command():
    """Every destination is shown under one long option, the same in every command's --help,
    and the shared knobs under the chosen spellings; the old spellings appear in no help text."""
    spellings: dict[str, set[str]] = {}
    for name, parser in _subparsers().items():
        per_dest: dict[str, list] = {}
        for action in _shown(parser):
            per_dest.setdefault(action.dest, []).append(action)
            spellings.setdefault(action.dest, set()).update(
                o for o in action.option_strings if o.startswith("--"))
        assert all(len(a) == 1 for a in per_dest.values()), (name, per_dest)
        text = parser.format_help()
        for old in OLD:
            assert f"{old} " not in text and f"{old}\n" not in text, (name, old)
    twice = {dest: s for dest, s in spellings.items() if len(s) > 1}
    assert not twice, f"one knob under several spellings: {twice}"
    for dest, flag in CHOSEN.items():
        assert spellings[dest] == {flag}, (dest, spellings[dest])
    assert "noise_aug" not in spellings and "cfg" not in spellings and "ckpt" not in spellings


def _old_and_new():
    """(command, argv with an old spelling, argv with the new one) for every hidden alias."""
    import argparse

    values = {"guidance": "2.5", "noise_level": "7", "vae": "v.pt", "refiner": "r.pt", "out": "o.ply"}
    for name, parser in _subparsers().items():
        shown = {a.dest: a for a in _shown(parser)}
        for alias in (a for a in parser._actions if a.help is argparse.SUPPRESS):
            new = shown[alias.dest]
            for old in alias.option_strings:
                yield name, old, next(o for o in new.option_strings if o.startswith("--")), \
                    values[alias.dest]


def test_old_spellings_are_hidden_aliases_that_parse_to_the_same_arguments():
    from dg3dlab.cli import build_parser

    positionals = {"degrade": ["in.ply"], "refine": ["in.ply"], "eval-shapes": ["simple"]}
    required = {"degrade": ["-o", "x.ply"], "refine": ["-o", "x.ply"], "calibrate-ood": ["--out", "o"],
                "ablate": ["--out", "o"], "train-flow": ["--out", "x.pt"], "eval-shapes": ["--out", "o"]}
    seen = set()
    for name, old, new, value in _old_and_new():
        base = positionals.get(name, []) + ([] if old == "--output" else required.get(name, []))
        parse = build_parser().parse_args
        assert parse([name, *base, old, value]) == parse([name, *base, new, value]), (name, old)
        seen.add((name, old))
    assert {("refine", "--cfg"), ("refine", "--noise-aug"), ("eval-flow", "--cfg"), ("refine", "--ckpt"),
            ("eval-flow", "--ckpt"), ("eval-vae", "--ckpt"), ("refine", "--output"), ("degrade", "--output"),
            ("calibrate-ood", "--ckpt")} <= seen
    args = build_parser().parse_args(["eval-vae", "--ckpt", "v.pt"])
    assert args.vae == "v.pt" and not hasattr(args, "ckpt")


def test_every_command_module_registers_its_own_parser():
    """Each sub-command is one module: its name, help, options and the function that runs it."""
    from dg3dlab.cli.commands import COMMANDS

    parsers = _subparsers()
    assert [c.NAME for c in COMMANDS] == list(parsers)
    for command in COMMANDS:
        assert parsers[command.NAME].get_default("func") is command.run
    assert {"pairs", "train-vae", "train-flow", "ablate", "calibrate-ood", "eval-shapes"} == {
        c.NAME for c in COMMANDS if getattr(c, "COMMIT_AT_START", False)}


def test_no_function_of_the_command_line_is_longer_than_a_screen():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "dg3dlab"
    paths = list((root / "cli").rglob("*.py")) + list((root / "experiments").glob("o*.py"))
    long = [f"{p.relative_to(root)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
            for p in paths for node in ast.walk(ast.parse(p.read_text()))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > 80]
    assert not long, long


def test_unknown_ablation_rows_are_one_line_before_any_work(tmp_path, capsys):
    assert main(["ablate", "--preset", "smoke", "--rows", "full,nope", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dg3dlab: error: unknown rows nope; choose from coarse")
    assert not (tmp_path / "o").exists()
