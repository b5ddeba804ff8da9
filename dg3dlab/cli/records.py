"""What the ``dg3dlab`` commands write down beside their results: the command line, and the
manifests (``<checkpoint>.manifest.json``, a run folder's ``manifest.json``) that hold it."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Mapping

from dg3dlab.core.atomic import atomic_write_text


def recorded_command(args, options: Mapping[str, object] | None = None) -> str:
    """The command line a manifest or record keeps: ``dg3dlab`` and the arguments as given
    (``args.argv``, set by :func:`dg3dlab.cli.main`), each shell-quoted.

    With ``options`` (option → value, in order) it is the sub-command and these options instead,
    an option whose value is None, False or 0 left out: a canonical form that names, say, the
    checkpoint a default resolved to, whatever was typed.
    """
    if options is None:
        words = list(args.argv)
    else:
        words = [args.command]
        for option, value in options.items():
            if value:
                words += [option, str(value)]
    return "dg3dlab " + " ".join(shlex.quote(w) for w in words)


def relative_path(path) -> str:
    """``path`` relative to the working directory when it lies below it (manifests stay portable)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def update_manifest(ckpt: Path, fields: dict) -> Path:
    """Merge ``fields`` into ``<ckpt>.manifest.json`` (atomic) and return that path."""
    path = Path(ckpt).with_suffix(".manifest.json")
    data = json.loads(path.read_text()) if path.exists() else {}
    data.update(fields)
    atomic_write_text(path, json.dumps(data, indent=1))
    return path


def write_run_manifest(folder: Path, fields: dict) -> Path:
    """Write ``folder/manifest.json`` (atomic) with ``fields``; the manifest a previous call left
    there goes into its ``earlier_calls`` list, so a folder grown over several calls keeps every
    call's record (an unreadable one is replaced)."""
    path = Path(folder) / "manifest.json"
    manifest = dict(fields)
    if path.exists():
        try:
            earlier = json.loads(path.read_text())
            manifest["earlier_calls"] = earlier.pop("earlier_calls", []) + [earlier]
        except ValueError:
            pass
    atomic_write_text(path, json.dumps(manifest, indent=1))
    return path


def init_record(init: str | None) -> dict | None:
    """Where a warm-started run began: the start checkpoint and its own manifest (its command,
    commit, steps), so a fine-tuned checkpoint's whole recipe stays on record; None without one."""
    if init is None:
        return None
    start = Path(init).with_suffix(".manifest.json")
    held = json.loads(start.read_text()) if start.exists() else {}
    return {"checkpoint": relative_path(Path(init)),
            **{k: held[k] for k in ("command", "commit", "steps", "train_seconds", "lr", "init",
                                    "machine") if k in held}}
