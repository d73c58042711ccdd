"""DICOMweb in and out (dicomweb-client): QIDO-RS search, WADO-RS retrieval, STOW-RS store.

* ``volrend pacs find --url URL --modality CT --date 20250101-20250131`` lists the
  studies and series an archive holds (QIDO-RS), each series with its URL form;
* ``volrend render|info --dicomweb URL --study UID --series UID`` (or the URL form
  ``URL/studies/UID/series/UID`` as INPUT) retrieves a series (WADO-RS) and builds the
  Volume in memory with the DICOM reader's own rules;
* ``volrend render ... --send URL`` stores the rendered Secondary Capture views
  (STOW-RS), see :mod:`volrend_app.dicom_output`.

``URL`` is the DICOMweb base (for Orthanc ``http://host:8042/dicom-web``); the
environment variable ``VOLREND_DICOMWEB`` gives a default for ``--url``/``--dicomweb``.
Server errors (unreachable, HTTP 4xx/5xx, a series that is not a volume) are
:class:`PacsError` with one line that names the URL; the CLI prints it and exits 2.

For the batch command: :func:`find_series` is a QIDO query as a list of series whose
``url`` is a job's input for :func:`load_url`, and :func:`store` sends a job's
instances back (built by :func:`volrend_app.dicom_output.secondary_captures`).
"""

from __future__ import annotations

import datetime
import fnmatch
import json
import os
import re
import sys
from dataclasses import asdict, dataclass

from volrend.errors import VolrendError

from volrend_app.arguments import DICOMWEB_URL_ENV as ENV_URL  # noqa: E402  (the parser names it too)
TIMEOUT_S = 60.0
DUPLICATE_SOP_INSTANCE = 0x0111  # PS3.4 storage status "Duplicate SOP Instance" (a STOW-RS FailureReason)
RETRIES = 3
_URL_FORM = re.compile(r"^(?P<base>https?://[^?#]+?)/studies/(?P<study>[0-9.]+)/series/(?P<series>[0-9.]+)/?$")
_URL_SAFE = re.compile(r"^[A-Za-z0-9._-]+$")  # a query value that urlencode leaves as it is
_DATE = re.compile(r"^(\d{8})?(-)?(\d{8})?$")


class PacsError(VolrendError):
    """A DICOMweb server could not be reached, refused a request, or sent no volume."""


# ------------------------------------------------------------------ URLs and errors
def check_url(url: str, what: str = "--url") -> str:
    """The DICOMweb base URL without a trailing slash; PacsError unless http(s)://host...."""
    text = str(url or "").strip()
    if not re.match(r"^https?://[^/\s]+", text):
        raise PacsError(f"{what} must be a DICOMweb base URL such as http://host:8042/dicom-web, got {url!r}")
    return text.rstrip("/")


def parse_series_url(text: str):
    """``(base, study, series)`` from ``BASE/studies/UID/series/UID``, or None for other text."""
    m = _URL_FORM.match(str(text or "").strip())
    if not m:
        return None
    return m.group("base"), m.group("study"), m.group("series")


def series_url(base: str, study: str, series: str) -> str:
    """The WADO-RS URL of a series: ``BASE/studies/STUDY/series/SERIES``."""
    return f"{base.rstrip('/')}/studies/{study}/series/{series}"


def _client(url: str):
    from dicomweb_client.api import DICOMwebClient

    client = DICOMwebClient(check_url(url), timeout=TIMEOUT_S)
    # dicomweb-client retries every failed request 5 times with waits doubling from 1 s
    # (about 30 s for a refused connection); 3 tries from 0.25 s still ride out a busy
    # server's 503/429 and keep "unreachable" quick.
    client.set_http_retry_params(retry=True, max_attempts=RETRIES, wait_exponential_multiplier=250)
    return client


def _server_error(exc, url: str, what: str) -> PacsError:
    """One line for a requests exception raised while ``what`` at ``url``."""
    import requests

    if isinstance(exc, requests.HTTPError) and exc.response is not None:
        code = exc.response.status_code
        reason = exc.response.reason or ""
        if code == 404:
            return PacsError(f"{url}: not found (HTTP 404) while {what}; check the URL and the UIDs "
                             "(volrend pacs find lists what the archive holds)")
        detail = " ".join((exc.response.text or "").split())[:200]
        return PacsError(f"{url}: the server refused {what} (HTTP {code} {reason})" + (f": {detail}" if detail else ""))
    if isinstance(exc, requests.Timeout):
        return PacsError(f"{url}: no answer within {TIMEOUT_S:g} s while {what}")
    if isinstance(exc, requests.ConnectionError):
        return PacsError(f"{url}: cannot reach the DICOMweb server while {what} (is it running, is the URL right?)")
    return PacsError(f"{url}: {what} failed ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})")


def _call(url: str, what: str, fn, *a, **kw):
    import requests

    try:
        return fn(*a, **kw)
    except requests.RequestException as exc:
        raise _server_error(exc, url, what) from None
    except (ValueError, KeyError, TypeError) as exc:  # a reply that is not DICOM JSON / multipart
        if isinstance(exc, VolrendError):
            raise
        raise PacsError(f"{url}: the server's answer while {what} is not DICOMweb "
                        f"({type(exc).__name__}: {' '.join(str(exc).split())[:160]})") from None


# ------------------------------------------------------------------ QIDO-RS
@dataclass(frozen=True)
class SeriesRecord:
    """One series found by :func:`find_series` (strings as the archive returned them)."""

    study_uid: str
    series_uid: str
    modality: str
    series_number: str
    series_description: str
    instances: int | None
    study_date: str
    study_description: str
    patient_name: str
    patient_id: str
    url: str
    manufacturer: str = ""

    @property
    def base(self) -> str:
        """The DICOMweb base URL the series was found at."""
        return self.url.split("/studies/", 1)[0]

    def to_dict(self) -> dict:
        """The record as a JSON-ready dict."""
        return asdict(self)


def check_date(text: str | None) -> str | None:
    """A QIDO date or range (``YYYYMMDD``, ``YYYYMMDD-YYYYMMDD``, open ends allowed)."""
    if text is None:
        return None
    t = text.strip().replace("/", "")
    m = _DATE.match(t)
    if not t or not m or not (m.group(1) or m.group(3)) or (m.group(1) and m.group(3) and not m.group(2)):
        raise PacsError(f"--date must be YYYYMMDD or a range YYYYMMDD-YYYYMMDD (either end may be left out), "
                        f"got {text!r}")
    for d in (m.group(1), m.group(3)):
        if d:
            try:
                datetime.datetime.strptime(d, "%Y%m%d")
            except ValueError:
                raise PacsError(f"--date: {d} is not a calendar date") from None
    return t


def _value(record: dict, tag: str, default=""):
    item = record.get(tag) or {}
    values = item.get("Value") or []
    if not values:
        return default
    v = values[0]
    if isinstance(v, dict):  # a person name
        return str(v.get("Alphabetic", ""))
    return v


def check_query(modality: str | None = None, study: str | None = None, limit: int | None = None) -> None:
    """PacsError for a query value no archive can match (before any request is made)."""
    if modality is not None and not re.match(r"^[A-Za-z0-9_]{1,16}$", modality):
        raise PacsError(f"--modality must be a DICOM modality such as CT or MR, got {modality!r}")
    if study is not None and not re.match(r"^[0-9]+(\.[0-9]+)*$", study):
        raise PacsError(f"--study must be a Study Instance UID (digits and dots), got {study!r}")
    if limit is not None and limit < 1:
        raise PacsError(f"--limit must be at least 1, got {limit}")


def find_series(url: str, modality: str | None = None, date: str | None = None, patient_id: str | None = None,
                patient_name: str | None = None, study: str | None = None, limit: int | None = None,
                series_description: str | None = None) -> list:
    """Search an archive for series (QIDO-RS: the matching studies, then their series).

    Parameters
    ----------
    url : str
        DICOMweb base URL.
    modality : str, optional
        Modality of the series (``CT``, ``MR``); the studies are searched by Modalities
        in Study.
    date : str, optional
        Study Date, ``YYYYMMDD`` or a range ``YYYYMMDD-YYYYMMDD`` (open ends allowed).
    patient_id, patient_name : str, optional
        Patient ID and Patient's Name, with the wildcards ``*`` and ``?`` (the name
        case-insensitive, as archives match names).  A value that a URL carries
        unchanged (letters, digits, ``.-_``) is sent to the archive; every value is
        matched here on the study records too, because Orthanc 1.10 matches nothing once
        a ``*``, ``^`` or space is percent-encoded in the URL.
    study : str, optional
        One Study Instance UID.
    limit : int, optional
        At most this many studies.
    series_description : str, optional
        Series Description, with the wildcards ``*`` and ``?`` (case-sensitive, as DICOM
        matches it).  Matched here on the description every series record returns, not
        sent to the archive: Orthanc 1.10 matches nothing once a value's ``*`` or space
        is percent-encoded in the URL, and a comma would make it a list of values.

    Returns
    -------
    list of SeriesRecord
        In the archive's study order, then by Series Number.

    Raises
    ------
    PacsError
        Unreachable server, an HTTP error, a bad date, modality or study UID.
    """
    base = check_url(url)
    check_query(modality, study, limit)
    client = _client(base)
    filters = {}
    if modality:
        filters["ModalitiesInStudy"] = modality.upper()
    date = check_date(date)
    if date:
        filters["StudyDate"] = date
    matched_here = []  # (tag, pattern, case-insensitive) checked on each study record
    for keyword, tag, value, fold in (("PatientID", "00100020", patient_id, False),
                                      ("PatientName", "00100010", patient_name, True)):
        if value:
            matched_here.append((tag, value, fold))
            if _URL_SAFE.match(value):
                filters[keyword] = value
    if study:
        filters["StudyInstanceUID"] = study
    # One page per query, not dicomweb-client's get_remaining (it did not return in a trial
    # against Orthanc 1.10): Orthanc answers with every match unless its LimitFindResults
    # is set, and --limit caps the studies (here, after the matching, when a value was not sent).
    sent_all = all(_URL_SAFE.match(value) for _, value, _ in matched_here)
    studies = _call(base, "searching for studies (QIDO-RS)", client.search_for_studies, search_filters=filters,
                    limit=limit if sent_all else None, fields=["StudyDescription"])
    studies = [st for st in studies if all(_matches(str(_value(st, tag)), value, fold)
                                           for tag, value, fold in matched_here)]
    if limit is not None:
        studies = studies[:limit]
    out = []
    for st in studies:
        study_uid = str(_value(st, "0020000D"))
        if not study_uid:
            continue
        series_filters = {"Modality": modality.upper()} if modality else {}
        # Manufacturer (a series attribute: General Equipment) tells volrend's own views apart.
        found = _call(base, f"searching for the series of study {study_uid} (QIDO-RS)", client.search_for_series,
                      study_uid, search_filters=series_filters, fields=["Manufacturer"])
        rows = []
        for se in found:
            series_uid = str(_value(se, "0020000E"))
            if series_description and not _matches(str(_value(se, "0008103E")), series_description):
                continue
            count = _value(se, "00201209", None)
            rows.append(SeriesRecord(
                study_uid=study_uid, series_uid=series_uid, modality=str(_value(se, "00080060")),
                series_number=str(_value(se, "00200011")), series_description=str(_value(se, "0008103E")),
                instances=None if count in (None, "") else int(count), study_date=str(_value(st, "00080020")),
                study_description=str(_value(st, "00081030")), patient_name=str(_value(st, "00100010")),
                patient_id=str(_value(st, "00100020")), url=series_url(base, study_uid, series_uid),
                manufacturer=str(_value(se, "00080070"))))
        rows.sort(key=lambda r: (float(r.series_number) if _isnum(r.series_number) else float("inf"), r.series_uid))
        out.extend(rows)
    return out


def _matches(text: str, pattern: str, fold: bool = False) -> bool:
    """DICOM wildcard matching: ``*`` any run of characters, ``?`` one; nothing else special."""
    if fold:
        text, pattern = text.upper(), pattern.upper()
    return fnmatch.fnmatchcase(text, pattern.replace("[", "[[]"))


def _isnum(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_table(records) -> str:
    """The text listing of ``volrend pacs find``: a line per study, an indented line per series."""
    lines, last = [], None
    for r in records:
        if r.study_uid != last:
            last = r.study_uid
            date = r.study_date or "no date"
            desc = f" {r.study_description!r}" if r.study_description else ""
            lines.append(f"study {r.study_uid}  {date}  {r.patient_name or '-'} ({r.patient_id or '-'}){desc}")
        n = "?" if r.instances is None else str(r.instances)
        lines.append(f"  series {r.series_uid}  {r.modality or '-'}  #{r.series_number or '-'}  {n} instances  "
                     f"{r.series_description!r}")
        lines.append(f"    {r.url}")
    return "\n".join(lines)


# ------------------------------------------------------------------ WADO-RS
def load_series(url: str, study: str, series: str, strict: bool = False):
    """Retrieve one series (WADO-RS) and build its Volume in memory.

    Parameters
    ----------
    url : str
        DICOMweb base URL.
    study, series : str
        Study and Series Instance UIDs.
    strict : bool
        As the DICOM reader's ``strict`` (refuse uneven slices instead of resampling).

    Returns
    -------
    Volume
        As from the DICOM folder reader, ``source`` holding the series' patient, study
        and series attributes; ``name`` the series URL.

    Raises
    ------
    PacsError
        Unreachable server, HTTP 404 (no such study or series) or another HTTP error,
        no instances, or a series that is not a volume (the reader's reason).
    """
    from volrend.errors import ReaderError
    from volrend_plugins.readers.dicom import load_dicom_datasets

    base = check_url(url)
    for uid, what in ((study, "--study"), (series, "--series")):
        if not uid or not re.match(r"^[0-9]+(\.[0-9]+)*$", uid):
            raise PacsError(f"{what} must be a DICOM UID (digits and dots), got {uid!r}")
    where = series_url(base, study, series)
    datasets = _call(where, "retrieving the series (WADO-RS)", _client(base).retrieve_series, study, series)
    if not datasets:
        raise PacsError(f"{where}: the series has no instances")
    _check_volume_like(datasets, where)
    try:
        return load_dicom_datasets(datasets, series=series, strict=strict, where=where, name=where)
    except ReaderError as exc:
        text = str(exc)
        if not text.startswith(where):
            text = f"{where}: {text}"
        raise PacsError(f"{text} (this series is not a volume volrend can render)") from None


def _check_volume_like(datasets, where: str):
    """PacsError for a series of colour or Secondary Capture images (e.g. volrend's own views), or of
    one 2-D image (a localizer, a screenshot): nothing to cast rays through."""
    from pydicom.uid import UID

    colour = [ds for ds in datasets if int(ds.get("SamplesPerPixel", 1) or 1) != 1]
    no_position = [ds for ds in datasets if "ImagePositionPatient" not in ds
                   and "PerFrameFunctionalGroupsSequence" not in ds and "SharedFunctionalGroupsSequence" not in ds]
    frames = sum(int(ds.get("NumberOfFrames", 1) or 1) for ds in datasets)
    if colour or (no_position and len(no_position) == len(datasets)) or frames < 2:
        kinds = sorted({UID(str(ds.get("SOPClassUID", ""))).name or "unknown SOP class" for ds in datasets})
        why = ("colour (RGB) images" if colour else "images without Image Position (Patient)" if no_position
               else "a single 2-D image")
        raise PacsError(f"{where}: not a volume: {len(datasets)} instance{'s' if len(datasets) != 1 else ''} of "
                        f"{', '.join(kinds)}, {why}"
                        + (" (a rendered view series cannot be rendered again)" if colour or no_position else ""))


def load_url(text: str, strict: bool = False):
    """:func:`load_series` of a series URL ``BASE/studies/UID/series/UID`` (a batch job's input).

    Raises
    ------
    PacsError
        ``text`` is not a series URL, or as :func:`load_series`.
    """
    parsed = parse_series_url(text)
    if parsed is None:
        raise PacsError(f"{text!r} is not a DICOMweb series URL (BASE/studies/UID/series/UID)")
    return load_series(*parsed, strict=strict)


def check_reachable(url: str, what: str = "--send") -> str:
    """The base URL, after a one-study QIDO-RS search shows that the archive answers there.

    Raises
    ------
    PacsError
        A URL that is not http(s), an unreachable server, or an HTTP error (e.g. 404 for a
        wrong DICOMweb root).
    """
    base = check_url(url, what)
    _call(base, f"checking the archive named by {what} (QIDO-RS)", _client(base).search_for_studies, limit=1)
    return base


# ------------------------------------------------------------------ STOW-RS
def store(url: str, datasets) -> None:
    """Store instances with STOW-RS.

    Parameters
    ----------
    url : str
        DICOMweb base URL.
    datasets : sequence of pydicom.Dataset
        Instances of one study.

    Raises
    ------
    PacsError
        Unreachable server, an HTTP error, or a reply that lists failed instances (other
        than "Duplicate SOP Instance": the archive holds that instance already, as after
        a batch job that is run again with the same UIDs).
    """
    base = check_url(url, "--send")
    datasets = list(datasets)
    study = str(datasets[0].StudyInstanceUID) if datasets else None
    reply = _call(base, f"storing {len(datasets)} instances (STOW-RS)", _client(base).store_instances, datasets,
                  study_instance_uid=study)
    failed = reply.get("FailedSOPSequence") if reply is not None else None
    failed = [item for item in failed or [] if _failure_reason(item) != DUPLICATE_SOP_INSTANCE]
    if failed:
        reasons = sorted({str(item.get("FailureReason", "?")) for item in failed})
        raise PacsError(f"{base}: the server refused {len(failed)} of {len(datasets)} instances "
                        f"(STOW-RS failure reason {', '.join(reasons)})")


def _failure_reason(item) -> int | None:
    try:
        return int(item.get("FailureReason"))
    except (TypeError, ValueError):
        return None


# ------------------------------------------------------------------ CLI glue
def wants_dicomweb(args) -> bool:
    """True when the command line names a DICOMweb series (options or the URL form)."""
    return bool(getattr(args, "dicomweb", None) or getattr(args, "study", None)
                or parse_series_url(getattr(args, "input", None) or ""))


def load_from_args(args):
    """``(Volume, ReaderSpec)`` for a DICOMweb source named on the command line."""
    from volrend.registry import ReaderSpec

    parsed = parse_series_url(args.input or "")
    if parsed and (args.dicomweb or args.study):
        raise PacsError("give the series either as a URL (INPUT) or with --dicomweb/--study/--series, not both")
    if parsed:
        base, study, series = parsed
        if args.series and args.series != series:
            raise PacsError(f"--series {args.series} differs from the series in the URL {args.input}")
    else:
        if args.input is not None:
            raise PacsError(f"give either INPUT ({args.input}) or --dicomweb URL --study UID --series UID, not both")
        base = args.dicomweb or os.environ.get(ENV_URL)
        if not base:
            raise PacsError(f"--study needs --dicomweb URL (or ${ENV_URL})")
        check_url(base, "--dicomweb")
        study, series = args.study, args.series
        if not study or not series:
            raise PacsError("--dicomweb needs --study UID and --series UID (volrend pacs find lists them)")
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        volume = load_series(base, study, series, strict=bool(getattr(args, "strict", False)))
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    spec = ReaderSpec(name="dicomweb", load=lambda *a, **k: volume, description="DICOMweb series (WADO-RS)")
    return volume, spec


def run(args) -> int:
    """Run ``volrend pacs find``; returns the exit status (errors propagate to ``main``)."""
    if not args.url:
        raise PacsError(f"pacs find needs --url URL (or ${ENV_URL})")
    if args.limit is not None and args.limit < 1:
        raise PacsError(f"--limit must be at least 1, got {args.limit}")
    records = find_series(args.url, modality=args.modality, date=args.date, patient_id=args.patient_id,
                          patient_name=args.patient_name, study=args.study, limit=args.limit)
    if args.json:
        print(json.dumps([r.to_dict() for r in records], indent=2))
    elif records:
        print(format_table(records))
    else:
        print("no series found", file=sys.stderr)
    return 0
