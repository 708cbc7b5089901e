"""CMU motion-capture names (``SS_TT``), the local data root, and download into a cache.

Layout of a data root (the same as ``../shared/data/cmu`` and as the CMU web site)::

    <root>/subjects/SS/SS.asf        skeleton of subject SS
    <root>/subjects/SS/SS_TT.amc     trial TT of subject SS

Where the data root is (:func:`data_root`, read at call time, nothing cached at import):

1. the ``root`` argument, when given;
2. else the environment variable ``MOTIONBASE_DATA``, when set and non-empty;
3. else the user cache folder :func:`cache_root`: ``$XDG_CACHE_HOME/motionbase/cmu`` or
   ``~/.cache/motionbase/cmu`` (Linux and other POSIX), ``~/Library/Caches/motionbase/cmu`` (macOS),
   ``%LOCALAPPDATA%\\motionbase\\cache\\cmu`` (Windows).

Where a missing file is downloaded to: into the resolved root when its ``subjects/SS`` folder can be
created and written there, otherwise into :func:`cache_root` (so a read-only shared copy given by
``MOTIONBASE_DATA`` still works; the cache is also searched before downloading). Downloads come from
``<base_url>/SS/SS.asf`` and ``<base_url>/SS/SS_TT.amc`` with ``base_url`` from the argument, else the
environment variable ``MOTIONBASE_CMU_URL``, else :data:`CMU_BASE_URL`. A download is written to a
temporary file in the destination folder, fsync'ed and moved into place with :func:`os.replace`, so
a file at the final path is always complete; any failure removes the temporary file and raises
:class:`~motionbase.errors.DownloadError` naming the URL and the reason.
"""
from __future__ import annotations

import http.client
import os
import re
import socket
import sys
import tempfile
import urllib.error
import urllib.request
from pathlib import Path

from tqdm import tqdm

from motionbase._fs import fsync_dir
from motionbase.errors import DataNotFoundError, DownloadError, InputError

__all__ = [
    "CMU_BASE_URL",
    "DATA_ENV",
    "URL_ENV",
    "DEFAULT_TIMEOUT_S",
    "parse_trial_name",
    "parse_subject",
    "data_root",
    "cache_root",
    "asf_url",
    "amc_url",
    "subject_asf",
    "trial_paths",
    "download_file",
]

#: Public URL of the CMU Graphics Lab database's ``subjects`` folder (``<base>/SS/SS_TT.amc``).
CMU_BASE_URL = "http://mocap.cs.cmu.edu/subjects"
#: Environment variable naming a local data root (the folder that contains ``subjects/``).
DATA_ENV = "MOTIONBASE_DATA"
#: Environment variable overriding :data:`CMU_BASE_URL`.
URL_ENV = "MOTIONBASE_CMU_URL"
#: Seconds a download may wait on the network for each connect/read before failing.
DEFAULT_TIMEOUT_S = 30.0
#: Bytes read per chunk while downloading.
CHUNK_BYTES = 1 << 16
#: Folder names under the user cache / the data root.
_APP = "motionbase"
_DATASET = "cmu"
SUBJECTS_DIR = "subjects"

# Subjects are 2 digits (01..99) or 3 digits (100..999); trials are 2 digits (01..99).
_SUBJECT = r"(?:0[1-9]|[1-9][0-9]|[1-9][0-9]{2})"
_TRIAL = r"(?:0[1-9]|[1-9][0-9])"
_TRIAL_RE = re.compile(rf"({_SUBJECT})_({_TRIAL})")
_SUBJECT_RE = re.compile(_SUBJECT)
TRIAL_PATTERN = "SS_TT (subject of 2-3 digits, trial of 2 digits, e.g. '07_01', '127_03')"
SUBJECT_PATTERN = "SS (2-3 digits, e.g. '07', '127')"


# --------------------------------------------------------------------------------------------------
# names


def parse_trial_name(name: str) -> tuple[str, str]:
    """Split a CMU trial name ``"SS_TT"`` into ``(subject, trial)``, both strings.

    ``"07_01" -> ("07", "01")``, ``"127_03" -> ("127", "03")``. Leading zeros are significant (the
    CMU files are named with them): ``"7_1"`` and ``"007_01"`` are rejected.

    Raises:
        InputError: ``name`` is not a string of the form ``SS_TT``; the message shows the pattern.
    """
    if not isinstance(name, str):
        raise InputError(f"CMU trial name must be a str of the form {TRIAL_PATTERN}, got {type(name).__name__}")
    m = _TRIAL_RE.fullmatch(name)
    if m is None:
        raise InputError(f"invalid CMU trial name {name!r}: expected {TRIAL_PATTERN}")
    return m.group(1), m.group(2)


def parse_subject(subject: str | int) -> str:
    """Normalise a CMU subject id: ``"07" -> "07"``, ``7 -> "07"``, ``127 -> "127"``.

    A string must already be the two/three-digit CMU spelling; an int (1..999) is zero-padded to two
    digits.

    Raises:
        InputError: not a valid subject id; the message shows the pattern.
    """
    if isinstance(subject, bool) or not isinstance(subject, (str, int)):
        raise InputError(f"CMU subject must be a str of the form {SUBJECT_PATTERN} or an int, "
                         f"got {type(subject).__name__}")
    text = f"{subject:02d}" if isinstance(subject, int) else subject
    if _SUBJECT_RE.fullmatch(text) is None:
        raise InputError(f"invalid CMU subject {subject!r}: expected {SUBJECT_PATTERN}")
    return text


# --------------------------------------------------------------------------------------------------
# roots and URLs


def cache_root() -> Path:
    """The per-user download cache for the CMU files (see the module docstring); read at call time."""
    if sys.platform.startswith("win"):
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
        return Path(base) / _APP / "cache" / _DATASET
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / _APP / _DATASET
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    # The XDG spec says relative values are invalid and must be ignored.
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / _APP / _DATASET


def data_root(root: str | os.PathLike | None = None) -> Path:
    """The CMU data root: ``root``, else ``$MOTIONBASE_DATA``, else :func:`cache_root`.

    The folder need not exist. ``~`` is expanded.
    """
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get(DATA_ENV, "")
    if env:
        return Path(env).expanduser()
    return cache_root()


def _base_url(base_url: str | None) -> str:
    url = base_url if base_url is not None else (os.environ.get(URL_ENV) or CMU_BASE_URL)
    return url.rstrip("/")


def asf_url(subject: str | int, base_url: str | None = None) -> str:
    """``<base>/SS/SS.asf`` for a subject (``base`` as in :func:`trial_paths`)."""
    s = parse_subject(subject)
    return f"{_base_url(base_url)}/{s}/{s}.asf"


def amc_url(name: str, base_url: str | None = None) -> str:
    """``<base>/SS/SS_TT.amc`` for a trial (``base`` as in :func:`trial_paths`)."""
    s, t = parse_trial_name(name)
    return f"{_base_url(base_url)}/{s}/{s}_{t}.amc"


# --------------------------------------------------------------------------------------------------
# download


def _show_progress(progress: bool) -> bool:
    stream = sys.stderr
    return bool(progress) and stream is not None and hasattr(stream, "isatty") and stream.isatty()


def download_file(
    url: str,
    dest: str | os.PathLike,
    timeout: float = DEFAULT_TIMEOUT_S,
    progress: bool = True,
) -> Path:
    """Download ``url`` to ``dest`` atomically (temp file in the same folder, fsync, ``os.replace``).

    Args:
        url: http(s) or file URL.
        dest: final path; its folder is created.
        timeout: seconds for the connection and for each read.
        progress: show a tqdm progress bar (only when stderr is a terminal).

    Returns:
        ``dest`` as a Path.

    Raises:
        DownloadError: the server cannot be reached, answers with an HTTP error, times out, drops the
            connection, or sends fewer/more bytes than its Content-Length; or the file cannot be
            written. The message names the URL and the reason. No partial file is left behind.
    """
    dest = Path(dest)
    created = [d for d in (dest.parent, *dest.parent.parents) if not d.exists()]
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent)
    except OSError as e:
        _remove_empty(created)
        raise DownloadError(f"cannot download {url}: cannot write into {dest.parent} ({e})") from e
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as out:
            _fetch_into(url, out, dest.name, timeout, progress)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        _remove_empty(created)
        raise
    fsync_dir(dest.parent)
    return dest


def _fetch_into(url: str, out, label: str, timeout: float, progress: bool) -> None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            header = resp.headers.get("Content-Length")
            try:
                expected = int(header) if header is not None else None
            except ValueError:
                expected = None
            received = 0
            with tqdm(total=expected, unit="B", unit_scale=True, unit_divisor=1024, desc=label,
                      disable=not _show_progress(progress), leave=False) as bar:
                while True:
                    chunk = resp.read(CHUNK_BYTES)
                    if not chunk:
                        break
                    out.write(chunk)
                    received += len(chunk)
                    bar.update(len(chunk))
    except urllib.error.HTTPError as e:
        raise DownloadError(f"cannot download {url}: HTTP {e.code} {e.reason}") from e
    except urllib.error.URLError as e:
        raise DownloadError(f"cannot download {url}: {_reason(e.reason)}") from e
    except (socket.timeout, TimeoutError) as e:
        raise DownloadError(f"cannot download {url}: timed out after {timeout:g} s") from e
    except http.client.IncompleteRead as e:
        raise DownloadError(f"cannot download {url}: connection dropped, incomplete body ({e})") from e
    except (http.client.HTTPException, OSError) as e:
        raise DownloadError(f"cannot download {url}: {_reason(e)}") from e
    except ValueError as e:  # malformed URL (unknown scheme, bad port ...)
        raise DownloadError(f"cannot download {url}: invalid URL ({e})") from e
    if expected is not None and received != expected:
        raise DownloadError(
            f"cannot download {url}: incomplete body, received {received} of {expected} bytes "
            "(Content-Length); connection dropped?"
        )


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders a failed download created (deepest first), if they are still empty."""
    for d in folders:
        try:
            d.rmdir()
        except OSError:
            return


def _reason(r: object) -> str:
    if isinstance(r, (socket.timeout, TimeoutError)):
        return "timed out"
    if isinstance(r, BaseException):
        return f"{type(r).__name__}: {r}" if str(r) else type(r).__name__
    return str(r)


def _writable_dir(folder: Path) -> bool:
    """Whether ``folder`` could be created (if missing) and written, without creating anything."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            return False
        probe = probe.parent
    return probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)


def _resolve(
    rel: Path,
    url: str,
    root: str | os.PathLike | None,
    download: bool,
    timeout: float,
    progress: bool,
) -> Path:
    """Find ``rel`` under the data root (or the cache), downloading from ``url`` when allowed."""
    primary = data_root(root) / rel
    if primary.is_file():
        return primary
    cache = cache_root() / rel
    if cache != primary and cache.is_file():
        return cache
    if not download:
        where = str(primary) if cache == primary else f"{primary} (nor in the cache at {cache})"
        raise DataNotFoundError(f"CMU file not found: {where}; pass download=True to fetch it from {url}")
    dest = primary if _writable_dir(primary.parent) else cache
    return download_file(url, dest, timeout=timeout, progress=progress)


def subject_asf(
    subject: str | int,
    root: str | os.PathLike | None = None,
    download: bool = True,
    *,
    base_url: str | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
    progress: bool = True,
) -> Path:
    """Path of ``<root>/subjects/SS/SS.asf``, downloading it when missing (see the module docstring).

    Args:
        subject: ``"07"``, ``"127"`` or an int.
        root: data root (default ``$MOTIONBASE_DATA``, else the user cache).
        download: fetch a missing file; with False a missing file raises DataNotFoundError.
        base_url: URL of the ``subjects`` folder (default ``$MOTIONBASE_CMU_URL``, else
            :data:`CMU_BASE_URL`).
        timeout: network timeout in seconds.
        progress: show a progress bar (only on a terminal).

    Raises:
        InputError: invalid subject id.
        DataNotFoundError: missing and ``download`` is False; names the path.
        DownloadError: the download failed; names the URL.
    """
    s = parse_subject(subject)
    rel = Path(SUBJECTS_DIR) / s / f"{s}.asf"
    return _resolve(rel, asf_url(s, base_url), root, download, timeout, progress)


def trial_paths(
    name: str,
    root: str | os.PathLike | None = None,
    download: bool = True,
    *,
    base_url: str | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
    progress: bool = True,
) -> tuple[Path, Path]:
    """``(asf_path, amc_path)`` of trial ``"SS_TT"``: ``<root>/subjects/SS/SS.asf`` and ``SS_TT.amc``.

    Missing files are downloaded when ``download`` is True (see the module docstring for where);
    arguments as in :func:`subject_asf`.

    Raises:
        InputError: invalid trial name (the message shows the pattern ``SS_TT``).
        DataNotFoundError: a file is missing and ``download`` is False; names the path.
        DownloadError: a download failed; names the URL.
    """
    s, t = parse_trial_name(name)
    asf = subject_asf(s, root, download, base_url=base_url, timeout=timeout, progress=progress)
    rel = Path(SUBJECTS_DIR) / s / f"{s}_{t}.amc"
    amc = _resolve(rel, amc_url(name, base_url), root, download, timeout, progress)
    return asf, amc
