"""The resumable manifest and the results table of ``volrend batch``.

The manifest (``volrend-batch-manifest.jsonl`` in the output folder) is a log: one
JSON line per finished job, appended and flushed as each job ends, so a crash or a
Ctrl-C loses at most the line being written (a torn last line is ignored on reading).
Each line holds the job's name, the hash of its parameters (every render setting, the
preset's contents, the input files' names, sizes and modification times — for a
DICOMweb series its URL and instance count —, where the views are sent, and the volrend
version), the SHA-256 of every output file, and the series and instances sent.  A rerun
skips a job whose parameter hash is unchanged and whose outputs all exist with the
recorded hashes (a job that only sent its views: whose views were sent); at the end of
a run the log is rewritten, atomically, with one line per job.

The results table (``results.csv`` and ``results.json`` beside it) has one row per job
of the run: status (``done``, ``skipped``, ``failed``, ``cancelled``), error, wall time,
frames, samples, rays, the workers that ran it, its outputs, and the series it sent
(Series Instance UID and instance count).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
from pathlib import Path

from volrend.output import atomic_path

MANIFEST_NAME = "volrend-batch-manifest.jsonl"
RESULT_COLUMNS = ("job", "status", "error", "wall_s", "render_s", "load_s", "frames", "samples", "rays", "workers",
                  "input", "where", "outputs", "sent_series", "sent_instances")


def file_sha256(path) -> str:
    """SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def input_fingerprint(path) -> list:
    """Names (relative), sizes and modification times of an input file or every file under a folder.

    Cheap (no file is read), and it changes whenever a file is added, removed, rewritten
    or touched.  Hidden names are skipped, as the readers skip them.
    """
    path = Path(path)
    if path.is_file():
        st = path.stat()
        return [[path.name, st.st_size, st.st_mtime_ns]]
    out = []
    for root, dirs, files in os.walk(path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if name.startswith("."):
                continue
            p = Path(root) / name
            try:
                st = p.stat()
            except OSError:
                continue
            out.append([str(p.relative_to(path)), st.st_size, st.st_mtime_ns])
    return out


def param_hash(job, preset) -> str:
    """SHA-256 over everything that determines a job's outputs.

    Parameters
    ----------
    job : volrend_app.batch_jobs.Job
    preset : volrend.registry.Preset
        The resolved preset (its contents, so an edited preset file or plugin counts).

    Returns
    -------
    str
        Hex digest.
    """
    import volrend

    remote = getattr(job, "remote", False)  # a DICOMweb series: its URL and instance count are in the spec
    doc = {"spec": job.spec(), "preset": repr((preset.classification, preset.shading)),
           "input": [] if remote else input_fingerprint(job.input), "volrend": getattr(volrend, "__version__", "")}
    text = json.dumps(doc, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


class Manifest:
    """The manifest log of one output folder.

    Parameters
    ----------
    path : str or Path
        The ``.jsonl`` file; it need not exist yet.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.records = {}
        if self.path.is_file():
            for line in self.path.read_text(errors="replace").splitlines():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line torn by a crash
                if isinstance(rec, dict) and isinstance(rec.get("job"), str):
                    self.records[rec["job"]] = rec
        self._fh = None

    def is_done(self, name: str, phash: str) -> bool:
        """True when job ``name`` finished with parameters ``phash`` and its outputs are intact
        (or, for a job that writes nothing locally, its views were sent)."""
        rec = self.records.get(name)
        if not rec or rec.get("status") != "done" or rec.get("params") != phash:
            return False
        outputs = rec.get("outputs") or []
        if not outputs and not (rec.get("sent") or {}).get("instances"):
            return False
        for out in outputs:
            p = Path(out["path"])
            try:
                if p.stat().st_size != out["size"] or file_sha256(p) != out["sha256"]:
                    return False
            except OSError:
                return False
        return True

    def record(self, rec: dict) -> None:
        """Append one finished job's record and flush it to disk."""
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
        self._fh.write(json.dumps(rec, sort_keys=True) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records[rec["job"]] = rec

    def close(self) -> None:
        """Rewrite the log with one line per job (atomically) and close it."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if not self.records:
            return
        with atomic_path(self.path) as tmp:
            with open(tmp, "w", encoding="utf-8") as fh:
                for name in sorted(self.records):
                    fh.write(json.dumps(self.records[name], sort_keys=True) + "\n")


def write_results(csv_path, rows) -> tuple:
    """Write the per-job results as CSV and as JSON (same stem), atomically.

    Parameters
    ----------
    csv_path : str or Path
        The ``.csv`` file; the JSON goes beside it with the suffix ``.json``.
    rows : list of dict
        One per job, keys :data:`RESULT_COLUMNS` (``outputs`` a list of paths).

    Returns
    -------
    (Path, Path)
    """
    csv_path = Path(csv_path)
    json_path = csv_path.with_suffix(".json")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({**row, "outputs": ";".join(row.get("outputs") or []),
                         "workers": ";".join(row.get("workers") or [])})
    with atomic_path(csv_path) as tmp:
        tmp.write_text(buf.getvalue())
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps([{k: row.get(k) for k in RESULT_COLUMNS} for row in rows], indent=2) + "\n")
    return csv_path, json_path
