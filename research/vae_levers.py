"""Which training lever buys the classroom VAE the most, at one short budget from scratch.

    .venv/bin/python research/vae_levers.py [--steps 1500] [--shapes 30] [--only NAME ...]   # ~25 min a lever

Each lever is the classroom recipe (``dg3dlab train-vae --preset classroom``) with one setting
changed, trained from scratch on the same 714 training pairs for the same wall time: a lever that
makes each step costlier (more tokens, a wider model) gets fewer steps, a cheaper one (a smaller
batch) more. Then it is evaluated on the first ``--shapes`` held-out pairs (64³ narrow band 0.03,
100 k metric points — ``dg3dlab eval-vae --max-shapes N --narrow-band 0.03``). A short budget
ranks levers, it does not predict a 2-hour model's figures: every row is still worse than a long run.

``--step-cost`` times a training step of each lever that changes the model or the batch's size
against the recipe's (alternating, random batches; every run is added to
``results/vae-levers/step_cost.json``): what a lever's share of the step budget rests on.

``--test-time`` instead measures levers that need no training, on the shipped checkpoint: more
surface points given to the encoder, more tokens (FPS query points) than it was trained with, the
mean field of several encodings (``eval-vae --encodings K``), another iso-level than 0 (``eval-vae
--level L``: do the decoded surfaces sit off zero?). ``--split train`` measures them on training
pairs instead (to choose a setting without looking at the held-out pairs).

Results go to ``results/vae-levers/levers.json`` (rewritten atomically after every lever, so an
interrupted run keeps what it finished and a re-run skips it) and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.vae.evaluate import evaluate_vae
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae
from dg3dlab.vae.config import vae_presets

@dataclass(frozen=True)
class Lever:
    what: str                                            # what changes against the classroom recipe
    train: dict = field(default_factory=dict)            # VAETrainConfig overrides
    model: dict = field(default_factory=dict)            # VAEConfig overrides
    steps_share: float = 1.0   # of --steps: a costlier step gets fewer steps, for the same wall time


# "baseline" is the classroom recipe itself
LEVERS: dict[str, Lever] = {
    "baseline": Lever("the classroom recipe"),
    "sharp": Lever("80 % of near-surface queries at σ = 0.005 (default: half)", {"sharp_share": 0.8}),
    "fine-only": Lever("fine shapes only in a batch (default: 75 %)", {"fine_fraction": 1.0}),
    "tight-truncation": Lever("SDF truncated at ±0.02 (default: ±0.05)", {"truncation": 0.02}),
    # the same optimiser trajectory as baseline (averaging only reads the weights): the row
    # isolates the average exactly; 0.995 ≈ the last 200 of 1 500 steps
    "ema": Lever("the checkpoint is the weights' moving average, decay 0.995 (default: last weights)",
                 {"ema_decay": 0.995}),
    "lr-2e-3": Lever("peak learning rate 2e-3 (default: 1e-3)", {"lr": 2e-3}),
    # a smaller KL term lets the posterior narrow: less noise in the z the decoder trains on
    "low-kl": Lever("KL weight 1e-5 (default: 1e-4)", {"kl_weight": 1e-5}),
    # not a lever: the same recipe from another seed (initialisation and every draw), to show
    # how far two rows can differ by chance
    "baseline-seed1": Lever("the classroom recipe, seed 1 (default: 0)", {"seed": 1}),
    # capacity at about the same wall time: 950 of the 1 500 steps, from a first timing;
    # ``--step-cost`` then measured 1.80× the recipe's step for 512 tokens and 1.47× for width
    # 192 (results/vae-levers/step_cost.json): 833 and 1 020 steps would be the same wall time.
    # Each local-decoder query still reads its 16 nearest tokens, over half the surface each.
    "tokens-512": Lever("512 tokens (default: 256), 950 steps: about the same wall time",
                        model={"n_tokens": 512}, steps_share=950 / 1500),
    "width-192": Lever("width 192 (default: 128), 950 steps: about the same wall time",
                       model={"width": 192}, steps_share=950 / 1500),
    # the same, its steps scaled by the first --step-cost run's 1.47×: the recipe's wall time
    # (to within the VM's ±10 % drift of a step's cost)
    "width-192-equal": Lever("width 192 (default: 128), steps / 1.47 (its measured step cost): "
                             "the same wall time", model={"width": 192}, steps_share=1 / 1.47),
    # Among 4 096 random surface points the median nearest-neighbour gap is 0.008–0.016 (10
    # training shapes; 8 192: 0.006–0.011): a 2–5 % detail is only a few gaps wide.
    # Twice the points cost 1.46× a step (a first timing, alternating, one thread each).
    "points-8192": Lever("8 192 encoder points in training and use (default: 4 096), steps / 1.46: "
                         "the same wall time", model={"n_points": 8192}, steps_share=1 / 1.46),
    # twice the channels per token (free in compute: the bottleneck's two linear maps)
    "latent-32": Lever("32 latent channels per token (default: 16)", model={"latent_channels": 32}),
    # Smaller steps, more of them: the recipe is step-limited (1 500 → 3 000 steps bought
    # +0.036 IoU), so a cheaper, noisier gradient may buy more per minute. Step costs: batch 4
    # 0.39× the recipe's (the third --step-cost run) and 0.46× (an alternation in /tmp, not
    # stored), so 0.43×; 1 024 queries 0.69× (the third --step-cost run).
    "batch-4": Lever("4 shapes a batch (default: 8), steps / 0.43 (its measured step cost): "
                     "the same wall time", {"batch_size": 4}, steps_share=1 / 0.43),
    "queries-1024": Lever("1 024 SDF queries a shape (default: 2 048), steps / 0.69 (its measured "
                          "step cost): the same wall time", {"n_sdf_queries": 1024},
                          steps_share=1 / 0.69),
    # Batch 4 won (IoU 0.834 vs 0.807): how far does it go? Costs from the fourth --step-cost
    # run (which also timed batch 4 at 0.51×: its share above was ~5–15 % generous).
    "batch-2": Lever("2 shapes a batch (default: 8), steps / 0.29 (its measured step cost): "
                     "the same wall time", {"batch_size": 2}, steps_share=1 / 0.29),
    "batch-4-queries-1024": Lever("4 shapes a batch and 1 024 SDF queries a shape, steps / 0.38 "
                                  "(its measured step cost): the same wall time",
                                  {"batch_size": 4, "n_sdf_queries": 1024}, steps_share=1 / 0.38),
    # The plain k-nearest decoder's field jumps where a query's 16 nearest tokens
    # change (6e-4 on average at the shipped VAE's surfaces); the window makes it continuous.
    # Its step cost: 0.95× batch 4's (one alternation, another job running), so batch 4's share.
    "batch-4-window": Lever("4 shapes a batch and the windowed local decoder (a continuous field), "
                            "steps / 0.43 as batch-4", {"batch_size": 4},
                            model={"decoder_window": True}, steps_share=1 / 0.43),
}


def run_lever(name: str, lever: Lever, budget: int, shapes: int, data: str, out: Path) -> dict:
    steps = round(budget * lever.steps_share)
    model_cfg, train_cfg = vae_presets("classroom", steps=steps)
    model_cfg, train_cfg = replace(model_cfg, **lever.model), replace(train_cfg, **lever.train)
    t0 = time.perf_counter()
    result = train_vae(out / name / "vae.pt", model_cfg, train_cfg, data, resume=True,
                       preset="classroom")
    model, _ = build_vae_from_checkpoint(result.checkpoint)
    report = evaluate_vae(model, data, max_shapes=shapes, narrow_band=0.03)
    return {"lever": name, "overrides": lever.train, "model_overrides": lever.model,
            "steps": steps, "budget_steps": budget,
            "train_seconds": round(result.seconds, 1),
            "wall_seconds": round(time.perf_counter() - t0, 1),
            "final_heldout_batch": result.final, "eval": report.as_json(),
            "train_config": asdict(train_cfg), "model_config": asdict(model_cfg)}


# name → VAEConfig overrides applied to a trained model at evaluation only; "encodings" and
# "level" are evaluate_vae's: mesh the mean field of that many encodings
# (dg3dlab.vae.autoencoding.ensemble_sdf); mesh the level set SDF = level instead of the zero set
TEST_TIME: dict[str, dict] = {
    "as trained (4 096 points, 256 tokens)": {},
    "8 192 encoder points": {"n_points": 8192},
    "16 384 encoder points": {"n_points": 16384},
    "8 192 points, 384 tokens": {"n_points": 8192, "n_tokens": 384},
    "mean field of 4 encodings": {"encodings": 4},
    "mean field of 8 encodings": {"encodings": 8},
    "iso-level -0.002": {"level": -0.002},
    "iso-level -0.001": {"level": -0.001},
    "iso-level +0.001": {"level": 0.001},
    "iso-level +0.002": {"level": 0.002},
}


def test_time_levers(checkpoint: str, shapes: int, data: str, names: list[str],
                     split: str = "heldout") -> list[dict]:
    model, _ = build_vae_from_checkpoint(checkpoint)
    trained = model.config
    rows = []
    for name in names:
        overrides = dict(TEST_TIME[name])
        encodings = overrides.pop("encodings", 1)
        level = overrides.pop("level", 0.0)
        model.config = replace(trained, **overrides)   # the encoder reads these at each call
        t0 = time.perf_counter()
        report = evaluate_vae(model, data, split=split, max_shapes=shapes, narrow_band=0.03,
                              progress=False, encodings=encodings, level=level)
        rows.append({"setting": name, "overrides": TEST_TIME[name], "split": split,
                     "eval": report.as_json(), "seconds": round(time.perf_counter() - t0, 1)})
        print(f"{name}: IoU {report.vae_fine['iou']:.4f}, CD-L1 {report.vae_fine['chamfer_l1']:.5f}, "
              f"F {report.vae_fine['fscore']:.4f}, headroom {report.headroom:.3f}", flush=True)
    model.config = trained
    return rows


def store_test_time(path: Path, rows: list[dict], checkpoint: str, commit: str) -> None:
    """Add measured rows to ``test_time.json``, replacing the same (setting, checkpoint, shapes);
    each row carries its own commit (HEAD when the run started) and machine (the file's first
    rows: the file's)."""
    stored = read_json(path, {"rows": []})
    legacy = {k: stored[k] for k in ("checkpoint", "commit", "machine", "note") if k in stored}
    old = [{**legacy, **r} for r in stored["rows"]]
    for r in rows:
        r.update(checkpoint=checkpoint, commit=commit, machine=machine())

    def same_as(r: dict) -> tuple:   # a re-measured row replaces its old self
        return r["setting"], r.get("checkpoint"), r["eval"]["n_shapes"], r.get("split", "heldout")

    same = {same_as(r) for r in rows}
    kept = [r for r in old if same_as(r) not in same]
    atomic_write_text(path, json.dumps(
        {"command": "python research/vae_levers.py --test-time --shapes S [--split SPLIT] [--settings ...]",
         "rows": kept + rows}, indent=1))


# VAETrainConfig fields that change what a step computes (the rest only change its numbers)
COST_FIELDS = ("batch_size", "n_sdf_queries")


def vae_step(train_overrides: dict, model_overrides: dict):
    """One classroom VAE training step (fp32) on a fixed random batch, with VAETrainConfig fields
    ``train_overrides`` and VAEConfig fields ``model_overrides``: the workload ``dg3dlab bench``
    times, built here from the public training API."""
    from dg3dlab.bench.models import training_step
    from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS
    from dg3dlab.vae.model import VecSetVAE
    from dg3dlab.vae.train import vae_loss

    torch.manual_seed(0)
    cfg = replace(VAE_PRESETS["classroom"], **model_overrides)
    tc = replace(VAE_TRAIN_PRESETS["classroom"], **train_overrides)
    model = VecSetVAE(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    b, n, q = tc.batch_size, cfg.n_points, tc.n_sdf_queries
    pts = torch.rand(b, n, 3, generator=g) - 0.5                                  # (B, N, 3)
    batch = {"points": pts, "normals": torch.nn.functional.normalize(pts, dim=-1),
             "queries": torch.rand(b, q, 3, generator=g) - 0.5,                   # (B, Q, 3)
             "sdf": torch.rand(b, q, generator=g) * 0.1}                          # (B, Q)
    return training_step(lambda: vae_loss(model, batch, tc, g, query_seed=0)[0], opt, False)[0]


def step_costs(rounds: int = 3, steps: int = 6) -> dict[str, float]:
    """Seconds per training step (median) of each lever that changes the model or the batch's
    size, and of the recipe, timed alternately in this process on random batches: what
    ``steps_share`` rests on."""
    from statistics import median

    from dg3dlab.core.hardware import retain_freed_memory

    retain_freed_memory()                # as training does
    torch.set_flush_denormal(True)
    # each costed setting once (width-192-equal is width-192's model)
    settings: dict[str, tuple[dict, dict]] = {"baseline": ({}, {})}
    for name, lever in LEVERS.items():
        train = {k: v for k, v in lever.train.items() if k in COST_FIELDS}
        if (lever.model or train) and (lever.model, train) not in settings.values():
            settings[name] = (lever.model, train)
    fns = {n: vae_step(train, model) for n, (model, train) in settings.items()}
    times: dict[str, list[float]] = {n: [] for n in fns}
    for _ in range(rounds):
        for name, step in fns.items():
            step()                                                   # warm-up
            for _ in range(steps):
                t0 = time.perf_counter()
                step()
                times[name].append(time.perf_counter() - t0)
    return {n: median(t) for n, t in times.items()}


def markdown(rows: list[dict]) -> str:
    lines = ["| lever | what changes | budget (steps taken) | train min | near-surface sign acc. (fine) | IoU | CD-L1 | F@0.01 | headroom |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: r.get("budget_steps", r["steps"])):
        e, fin = r["eval"], r["final_heldout_batch"]
        lines.append(f"| {r['lever']} | {LEVERS[r['lever']].what if r['lever'] in LEVERS else '?'} "
                     f"| {r.get('budget_steps', r['steps'])} ({r['steps']}) | {r['train_seconds'] / 60:.1f} "
                     f"| {fin.get('fine_sign_acc_near', float('nan')):.3f} | {e['vae_fine']['iou']:.3f} "
                     f"| {e['vae_fine']['chamfer_l1']:.4f} | {e['vae_fine']['fscore']:.3f} "
                     f"| {e['headroom']:.2f} |")
    return "\n".join(lines) + "\n"


def key(row: dict) -> tuple:
    """What makes two measured rows the same measurement (the step budget, not the steps taken)."""
    return row["lever"], row.get("budget_steps", row["steps"]), row["eval"]["n_shapes"]


def read_json(path: Path, empty: dict) -> dict:
    """The stored results at ``path``, or ``empty`` when none are stored yet."""
    return json.loads(path.read_text()) if path.exists() else empty


def read_rows(json_path: Path) -> dict:
    return read_json(json_path, {"rows": []})


def store_row(json_path: Path, row: dict) -> list[dict]:
    """Add ``row`` to ``levers.json`` (replacing the same measurement) and rewrite ``levers.md``.

    Read, merged and written under a lock: two levers trained side by side (one core each) both
    keep their row. Returns all rows.
    """
    json_path.parent.mkdir(parents=True, exist_ok=True)
    with open(json_path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = read_rows(json_path)
        done["rows"] = [r for r in done["rows"] if key(r) != key(row)] + [row]
        done["command"] = "python research/vae_levers.py --steps N --shapes S [--only ...]"
        atomic_write_text(json_path, json.dumps(done, indent=1))
        atomic_write_text(json_path.with_name("levers.md"), markdown(done["rows"]))
    return done["rows"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default="runs/pairs-classroom-s0")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--shapes", type=int, default=30, help="first N held-out pairs (with --test-time: of --split)")
    parser.add_argument("--only", nargs="+", choices=sorted(LEVERS), help="these levers only")
    parser.add_argument("--out", default="runs/vae-levers", help="checkpoints (resumable)")
    parser.add_argument("--results", default="results/vae-levers")
    parser.add_argument("--test-time", action="store_true",
                        help="evaluate the shipped checkpoint with test-time settings instead")
    parser.add_argument("--settings", nargs="+", choices=list(TEST_TIME),
                        help="with --test-time: these settings only")
    parser.add_argument("--split", default="heldout", choices=("heldout", "train"),
                        help="with --test-time: the first --shapes pairs of this split")
    parser.add_argument("--step-cost", action="store_true",
                        help="time a training step of each lever that changes the model instead")
    parser.add_argument("--vae", default="data_samples/checkpoints/vae_classroom.pt",
                        help="the checkpoint --test-time evaluates")
    args = parser.parse_args()

    results = Path(args.results)
    if args.step_cost:
        costs = step_costs()
        for name, sec in costs.items():
            print(f"{name}: {sec:.3f} s a step, {sec / costs['baseline']:.2f}× the recipe's")
        # every run is kept: on a shared 2-core machine a step's cost drifts by ±10 % within minutes
        cost_path = results / "step_cost.json"
        stored = read_json(cost_path, {"runs": []})
        stored = {"command": "python research/vae_levers.py --step-cost", "runs": stored["runs"] + [
            {"commit": git_commit(), "machine": machine(), "seconds_per_step": costs,
             "relative": {n: s / costs["baseline"] for n, s in costs.items()}}]}
        atomic_write_text(cost_path, json.dumps(stored, indent=1))
        return
    if args.test_time:
        commit = git_commit()   # read now: a run takes minutes and HEAD may move meanwhile
        rows = test_time_levers(args.vae, args.shapes, args.data, args.settings or list(TEST_TIME),
                                args.split)
        store_test_time(results / "test_time.json", rows, args.vae, commit)
        return
    json_path = results / "levers.json"
    have = {key(r) for r in read_rows(json_path)["rows"]}
    commit = git_commit()   # read now: a run takes minutes and HEAD may move meanwhile
    for name in args.only or list(LEVERS):
        if (name, args.steps, args.shapes) in have:
            print(f"{name}: already measured at {args.steps} steps, {args.shapes} shapes")
            continue
        row = run_lever(name, LEVERS[name], args.steps, args.shapes, args.data, Path(args.out))
        row.update(commit=commit, machine=machine())
        print(markdown(store_row(json_path, row)), flush=True)


if __name__ == "__main__":
    main()
