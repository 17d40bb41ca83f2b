"""Command line: ``ti-swdvib run SCENE [--set k=v ...]``, ``ti-swdvib scenes``, ``--version``.

Bad input (InputError, MeshError) prints one line on stderr and exits with status 2; so
does a run whose derived quantities are absurd or whose estimated cost is above the limits
of ti_swdvib.sanity (``--allow-long`` runs the latter anyway). A run that fails (e.g. an
instability) writes its summary with status "failed" and exits with status 1; Ctrl-C
writes status "interrupted" and exits with 130. Anything unexpected prints one line,
``internal error: ...`` with the path of a log holding the traceback, marks the output
folder ``status: failed`` and exits with status 1: never a raw traceback.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from .errors import InputError
from .params import parse_sets

def slug(params: dict) -> str:
    if not params:
        return "default"
    parts = []
    for k, v in params.items():
        v = Path(v).stem if isinstance(v, str) and ("/" in v or "." in v) else v
        parts.append(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}")
    return re.sub(r"[^A-Za-z0-9=._+-]", "_", "_".join(parts))[:120]


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr and exit status 2."""

    def error(self, message):
        sys.stderr.write(f"error: {self.prog}: {message} (see --help)\n")
        sys.exit(2)


def _parser() -> argparse.ArgumentParser:
    from . import __version__
    ap = OneLineParser(prog="ti-swdvib", description="Elastoplastic SW-DVIB lattice "
                                 "simulations of fracture in rock")
    ap.add_argument("--version", action="version", version=f"ti-swdvib {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    r = sub.add_parser("run", help="run a scene and write its results")
    r.add_argument("scene", help="scene name (in scenes/) or path to a scene .py file")
    r.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter (repeatable); values: int, float, true/false, none, text")
    r.add_argument("--out", help="output folder (default outputs/<scene>-<params>)")
    r.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"))
    r.add_argument("--precision", default="f64", choices=("f32", "f64"))
    r.add_argument("--quiet", action="store_true", help="no progress bar, no messages but errors")
    r.add_argument("--allow-long", action="store_true",
                   help="run even when the estimated cost is above 1e11 cell-steps or a day")
    r.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a checkpoint every N steps (the last two are kept)")
    r.add_argument("--movie", action="store_true", help="write movie.mp4 of the run")
    r.add_argument("--frames", action="store_true", help="keep the movie's PNG frames")
    r.add_argument("--gif", action="store_true", help="also write movie.gif")
    r.add_argument("--field", default=None,
                   choices=("damage", "plastic", "stress", "displacement"),
                   help="what colours the first specimen panel of the movie and final.png, "
                        "next to max principal stress (default: damage, or plastic strain "
                        "without fracture)")
    r.add_argument("--magnify", type=float, default=None,
                   help="displacement magnification of the pictures (default 10)")
    r.add_argument("--fields", action="store_true",
                   help="write a ParaView time series (fields/fields.pvd)")
    sub.add_parser("scenes", help="list the scenes with their parameters")
    b = sub.add_parser("bench", help="speed, and accuracy vs cost, reports")
    b.add_argument("what", choices=("speed", "accuracy"))
    b.add_argument("--quick", action="store_true", help="a small grid (minutes)")
    b.add_argument("--out", default=None, help="output folder (default outputs/bench-WHAT)")
    b.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"))
    b.add_argument("--peer", default=None, choices=("lammps",),
                   help="speed: also time LAMMPS (lmp on PATH) on the equivalent elastic "
                        "lattice, after a force check")
    b.add_argument("--cells", type=int, nargs="+", default=None,
                   help="speed: mesh sizes [cells] (default 10k 100k 1M; --quick 10k)")
    b.add_argument("--precision", nargs="+", default=["f64", "f32"], choices=("f64", "f32"))
    b.add_argument("--regularization", nargs="+", default=["cell", "paper"],
                   choices=("cell", "paper"),
                   help="accuracy: the regularizations to run (default both)")
    b.add_argument("--cases", nargs="+", default=None, metavar="CASE",
                   help="accuracy: the parts to run, of rock (rock_tension's sequences), bulk, "
                        "bend, init (initiation angles over dips), knob, bulk3d, separation "
                        "(bending run on to separation) (default all)")
    b.add_argument("--keep", default=None, metavar="CSV",
                   help="accuracy: report the rows not run (other regularizations or cases) "
                        "from this earlier accuracy.csv with the new ones")
    from .sweep import add_parser as add_sweep_parser
    add_sweep_parser(sub)
    rs = sub.add_parser("resume", help="continue a run from its last checkpoint")
    rs.add_argument("dir", help="the run folder")
    rs.add_argument("--quiet", action="store_true")
    return ap


def cmd_scenes(args) -> int:
    from .scene import list_scenes, scene_module
    for name in list_scenes():
        mod = scene_module(name)
        doc = (mod.__doc__ or "").strip().splitlines()
        print(f"{name}: {doc[0] if doc else ''}")
        for pname, (default, unit, help_, spec) in mod.PARAMS.items():
            allowed = spec.describe() if hasattr(spec, "describe") else ""
            print(f"    {pname} = {default!r} [{unit}]  {help_}  ({allowed})")
        print()
    return 0


RUN_META = "run.json"


def _check_out_folder(out: Path, meta: dict):
    """An existing folder may only be reused by a run of the same scene and parameters."""
    if not out.exists():
        return
    if not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a folder")
    old = out / RUN_META
    if old.exists():
        import json
        prev = json.loads(old.read_text())
        if (prev.get("scene"), prev.get("params")) != (meta["scene"], meta["params"]):
            raise InputError("--out", f"{out} holds a run of {prev.get('scene')} with other "
                             "parameters; choose another folder")
    elif any(out.iterdir()):
        raise InputError("--out", f"{out} is not empty and holds no ti-swdvib run; choose "
                         "another folder")


def cmd_run(args) -> int:
    from .output import write_json
    from .runner import load_scene
    from .scene import scene_module
    params = parse_sets(args.sets)
    mod = scene_module(args.scene)  # errors early
    name = Path(args.scene).stem
    out = Path(args.out) if args.out else Path("outputs") / f"{name}-{slug(params)}"
    scene_ref = str(Path(args.scene).resolve()) if args.scene.endswith(".py") else args.scene
    meta = {"scene": scene_ref, "params": params, "arch": args.arch,
            "precision": args.precision, "checkpoint_every": args.checkpoint_every,
            "allow_long": bool(args.allow_long)}
    _check_out_folder(out, meta)
    if args.checkpoint_every < 0:
        raise InputError("--checkpoint-every", f"must be >= 0 (got {args.checkpoint_every})")
    args._out, args._meta = out, meta  # where an internal error is recorded
    run = load_scene(args.scene, arch=args.arch, precision=args.precision, quiet=args.quiet,
                     allow_long=args.allow_long, **params)
    if not args.quiet and run.estimate is not None and run.estimate.long:
        print(f"long run allowed: {run.estimate.short()}", file=sys.stderr)
    del mod
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").unlink(missing_ok=True)
    write_json(out / RUN_META, meta)
    run.enable_checkpoints(out / "checkpoints", args.checkpoint_every)  # 0: only on Ctrl-C
    _add_recorders(run, out, args)
    return _run_and_write(run, out, args.quiet)


def _add_recorders(run, out, args):
    from .runner import DEFAULT_MAGNIFY, FieldRecorder, MovieRecorder
    if args.magnify is not None and not args.magnify >= 0:
        raise InputError("--magnify", f"must be >= 0 (got {args.magnify})")
    if (args.frames or args.gif) and not args.movie:
        raise InputError("--frames", "--frames and --gif need --movie")
    run.picture_field = args.field  # final.png's first panel
    if args.movie:
        run.recorders.append(MovieRecorder(
            run, out, field=args.field, frames=args.frames, gif=args.gif,
            magnify=DEFAULT_MAGNIFY if args.magnify is None else args.magnify))
    if args.fields:
        run.recorders.append(FieldRecorder(run, out))


def cmd_resume(args) -> int:
    import json
    from .runner import load_scene
    out = Path(args.dir)
    if not (out / RUN_META).is_file():
        raise InputError("dir", f"{out} holds no ti-swdvib run ({RUN_META} missing)")
    meta = json.loads((out / RUN_META).read_text())
    ckpts = sorted((out / "checkpoints").glob("ckpt-*.npz"))
    if not ckpts:
        raise InputError("dir", f"{out} has no checkpoint to resume from")
    args._out = out
    run = load_scene(meta["scene"], arch=meta["arch"], precision=meta["precision"],
                     quiet=args.quiet, allow_long=bool(meta.get("allow_long")),
                     **meta["params"])
    run.enable_checkpoints(out / "checkpoints", int(meta.get("checkpoint_every") or 0))
    try:
        run.restore(ckpts[-1])
    except Exception:  # the newest may be unreadable if the machine died writing it
        if len(ckpts) < 2:
            raise
        run.restore(ckpts[-2])
    (out / "summary.json").unlink(missing_ok=True)
    if not args.quiet:
        print(f"resuming {out} at step {run.sim.n_steps}", file=sys.stderr)
    return _run_and_write(run, out, args.quiet)


def _run_and_write(run, out, quiet) -> int:
    code = 0
    try:
        run.run(progress=not quiet)
    except KeyboardInterrupt:
        code = 130
    except Exception as exc:  # noqa: BLE001 - the summary says why; one line here
        log = _write_log(out, exc)
        print(f"run failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
              + (f" (traceback in {log})" if log else ""), file=sys.stderr)
        code = 1
    run.write(out)
    s = run.summary()
    if not quiet or code:
        peak_key = f"peak_{run.scene.peak}"
        peak = s.get(peak_key)
        print(f"results in {out}")
        print(f"status {s['status']}: {s['stop_reason']}")
        if peak is not None:
            unit = "Pa" if run.scene.peak == "stress" else run.units().get(run.scene.peak, "")
            extra = ""
            if run.scene.peak != "stress" and s.get("peak_stress") is not None:
                extra = f" (nominal stress {s['peak_stress']:.4g} Pa)"
            print(f"{peak_key} {peak:.4g} {unit}{extra} at strain {s['strain_at_peak']:.4g}; "
                  f"{s['steps']} steps, {s['cells']} cells, energy balance error "
                  f"{s['energy_balance_error']:.2g}")
        t = s.get("timing", {})
        if t.get("movie_frames"):
            print(f"movie {out / 'movie.mp4'}: {t['movie_frames']} frames, rendering "
                  f"{t['render_s']:.1f} s of {t['run_s']:.1f} s")
    return code


ERROR_LOG = "error.log"


def _write_log(out, exc) -> Path | None:
    """The traceback of ``exc`` into OUT/error.log (a temporary file without OUT)."""
    import tempfile
    import traceback
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    if out is not None:
        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            path = Path(out) / ERROR_LOG
            path.write_text(text)
            return path
        except OSError:
            pass
    try:
        fd, name = tempfile.mkstemp(prefix="ti-swdvib-error-", suffix=".log")
        with open(fd, "w") as f:
            f.write(text)
        return Path(name)
    except OSError:
        return None


def _internal_error(args, exc) -> int:
    """One line for an unexpected exception, its traceback in a log, the out folder (if
    any) marked failed; exit status 1."""
    out = getattr(args, "_out", None)
    log = _write_log(out, exc)
    line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    reason = f"internal error: {type(exc).__name__}" + (f": {line}" if line else "")
    if out is not None:
        try:
            from .output import write_json
            meta = getattr(args, "_meta", None)
            if meta is not None and not (Path(out) / RUN_META).exists():
                write_json(Path(out) / RUN_META, meta)
            summary = Path(out) / "summary.json"
            if not summary.exists():
                write_json(summary, {"scene": Path(str(getattr(args, "scene", ""))).stem,
                                     "status": "failed", "stop_reason": reason,
                                     "error_log": str(log) if log else None})
        except Exception:  # noqa: BLE001 - the one line below is what matters
            pass
    where = f" (traceback in {log})" if log else ""
    print(f"{reason}{where}".replace("\n", " "), file=sys.stderr)
    return 1


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "run":
            return cmd_run(args)
        if args.command == "scenes":
            return cmd_scenes(args)
        if args.command == "resume":
            return cmd_resume(args)
        if args.command == "sweep":
            from .sweep import cli_main
            return cli_main(args)
        if args.command == "bench":
            from . import bench
            out = args.out or f"outputs/bench-{args.what}"
            if args.what == "speed":
                bench.speed(out, quick=args.quick, arch=args.arch, peer=args.peer,
                            sizes=tuple(args.cells) if args.cells else None,
                            precisions=tuple(args.precision))
            else:
                from .convergence import CASES
                bench.accuracy(out, quick=args.quick, regularizations=args.regularization,
                               keep=args.keep, cases=tuple(args.cases or CASES))
            print(f"results in {out}")
            return 0
        ap.print_help()
        return 0
    except InputError as exc:  # MeshError is an InputError
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - never a raw traceback
        return _internal_error(args, exc)


if __name__ == "__main__":
    sys.exit(main())
