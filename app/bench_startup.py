"""``volrend bench startup``: how long a user waits, from the shell, for help and for a first picture.

Three commands, each in a fresh process, taking turns round by round so that the
drifts of a shared machine fall on all of them alike:

* ``volrend --help``;
* the README's main job, ``volrend render CT_HEAD --preset ct-skin-bone -o x.png``,
  **cold**: with an empty temporary ``NUMBA_CACHE_DIR`` (what a plain ``pip install``
  gives: every kernel the job uses is compiled);
* the same job **warm**: with the environment's numba cache (``NUMBA_CACHE_DIR`` as
  set, else numba's default ``__pycache__`` folders), primed by one untimed run first.

For each run it records the wall time (process start to exit, seen from here), and
for the render the time to the first frame and the numba compile time.  Those two
come from the ``startup`` record the render writes into ``--stats-json`` (see
:func:`volrend_app.cli.startup_record`): ``first_frame_unix_s`` is the child's
``time.time()`` when its first frame was done, from which this process subtracts
its own ``time.time()`` just before starting the child; ``compile_ms`` sums the
outermost ``numba:compile`` events (:class:`volrend_app.compiling.CompileWatch`).
It also records whether the child printed the first-compile notice.

Prints a markdown table (median, min, max over the runs) and, with ``--output``,
writes every run and the table as JSON.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from volrend_app.compiling import NOTICE


def volrend_command() -> list:
    """The command that starts ``volrend``: the console script beside this Python, else ``python -m``."""
    script = Path(sys.executable).with_name("volrend")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "volrend_app.cli"]


def main_job(volrend: list, input_path, output: Path, stats: Path, size=None) -> list:
    """The README's main job as an argv list, writing ``output`` and its ``--stats-json`` ``stats``."""
    argv = volrend + ["render", str(input_path), "--preset", "ct-skin-bone", "-o", str(output),
                      "--stats-json", str(stats)]
    if size is not None and tuple(size) != (512, 512):
        argv += ["--size", f"{size[0]}x{size[1]}"]
    return argv


def run_once(argv: list, env: dict, stats: Path | None = None) -> dict:
    """Run ``argv`` in a fresh process and time it.

    Returns
    -------
    dict
        ``wall_s``; for a render (``stats`` given) also ``first_frame_s`` (s from
        starting the process to the first frame being done), ``compile_s``, ``compiles``
        and ``notice`` (whether stderr had the first-compile line).

    Raises
    ------
    CLIError
        The command failed (its last line of stderr is in the message).
    """
    from volrend_app.inputs import CLIError

    if stats is not None and stats.exists():
        stats.unlink()
    started_unix = time.time()
    t = time.perf_counter()
    proc = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise CLIError(f"bench startup: {' '.join(argv[1:3])} ... exited with status {proc.returncode}: {last}")
    row = {"wall_s": wall}
    if stats is not None:
        record = json.loads(stats.read_text())["startup"]
        row.update(first_frame_s=record["first_frame_unix_s"] - started_unix,
                   compile_s=record["compile_ms"] / 1e3, compiles=record["compiles"],
                   notice=NOTICE in proc.stderr)
    return row


def summarize(rows: list, key: str) -> dict | None:
    """``{"median", "min", "max"}`` of ``key`` over ``rows`` (None when no row has it)."""
    vals = [r[key] for r in rows if r.get(key) is not None]
    if not vals:
        return None
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}


def table(runs: dict) -> str:
    """A markdown table of :func:`measure`'s ``runs`` (seconds: median, and min–max)."""
    def cell(stat):
        return "" if stat is None else f"{stat['median']:.2f} ({stat['min']:.2f}–{stat['max']:.2f})"

    lines = ["| command | runs | wall s | first frame s | compile s | compiles | notice |",
             "|---|---:|---:|---:|---:|---:|---|"]
    labels = {"help": "`volrend --help`", "cold": "main job, empty numba cache",
              "warm": "main job, warm numba cache"}
    for kind, rows in runs.items():
        if not rows:
            continue
        compiles = summarize(rows, "compiles")
        notices = [r["notice"] for r in rows if "notice" in r]
        lines.append(f"| {labels[kind]} | {len(rows)} | {cell(summarize(rows, 'wall_s'))} | "
                     f"{cell(summarize(rows, 'first_frame_s'))} | {cell(summarize(rows, 'compile_s'))} | "
                     f"{'' if compiles is None else int(compiles['median'])} | "
                     f"{'' if not notices else f'{sum(notices)}/{len(notices)}'} |")
    return "\n".join(lines)


def measure(input_path, cold: int = 3, warm: int = 5, size=None, log=sys.stderr) -> dict:
    """Run ``--help`` and the main job cold and warm, in turns; returns ``{"help": [...], "cold": [...], "warm": [...]}``.

    Parameters
    ----------
    input_path : path
        The volume of the main job (the README uses the bundled ``ct_head.vti``).
    cold, warm : int
        Runs with an empty cache, and runs with the warm cache (also the ``--help`` runs).
    size : (int, int), optional
        Image width and height in pixels (default the README's 512x512).
    """
    volrend = volrend_command()
    runs = {"help": [], "cold": [], "warm": []}
    with tempfile.TemporaryDirectory(prefix="volrend-bench-startup-") as tmp:
        tmp = Path(tmp)
        out, stats = tmp / "x.png", tmp / "stats.json"
        job = main_job(volrend, input_path, out, stats, size)
        env = dict(os.environ)
        print("bench startup: priming the warm cache (one untimed run) ...", file=log, flush=True)
        run_once(job, env, stats)
        for i in range(max(cold, warm)):
            if i < warm:
                runs["help"].append(run_once(volrend + ["--help"], env))
            if i < cold:
                cache = tmp / f"numba-cache-{i}"
                cache.mkdir()
                runs["cold"].append(run_once(job, {**env, "NUMBA_CACHE_DIR": str(cache)}, stats))
                print(f"bench startup: cold run {i + 1}/{cold}: {runs['cold'][-1]['wall_s']:.1f} s",
                      file=log, flush=True)
            if i < warm:
                runs["warm"].append(run_once(job, env, stats))
    return runs


def main(args) -> int:
    """``volrend bench startup [--cold N] [--warm N] [--input PATH] [--size WxH] [--output JSON]``."""
    from volrend.output import write_json

    if args.input is None:
        from volrend import data

        input_path = data.sample_path("ct_head.vti")
    else:
        input_path = Path(args.input)
    size = tuple(args.size)
    runs = measure(input_path, cold=args.cold, warm=args.warm, size=size)
    text = table(runs)
    print(text)
    if args.output:
        write_json(Path(args.output), {
            "machine": {"platform": platform.platform(), "processor": platform.processor(),
                        "cpus": os.cpu_count(), "python": platform.python_version()},
            "input": str(input_path), "size": list(size), "cold": args.cold, "warm": args.warm,
            "command": " ".join(main_job(["volrend"], input_path, Path("x.png"), Path("stats.json"), size)),
            "runs": runs,
            "summary": {kind: {key: summarize(rows, key) for key in ("wall_s", "first_frame_s", "compile_s")}
                        for kind, rows in runs.items()},
            "markdown": text,
        })
    return 0
