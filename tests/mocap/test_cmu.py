"""Tests of CMU names, data-root resolution and downloading (loopback HTTP servers only)."""
from __future__ import annotations

import functools
import hashlib
import http.server
import io
import re
import socket
import sys
import threading
from pathlib import Path

import pytest

from motionbase.errors import DataNotFoundError, DownloadError, InputError, MotionbaseError
from motionbase.mocap import cmu
from motionbase.mocap.cmu import (
    CMU_BASE_URL,
    amc_url,
    asf_url,
    cache_root,
    data_root,
    download_file,
    parse_subject,
    parse_trial_name,
    subject_asf,
    trial_paths,
)

SERVER_JOIN_S = 5.0
SLOW_HOLD_S = 5.0  # the slow handler gives up after this long even if the test never releases it
CLIENT_TIMEOUT_S = 0.3
DROP_DECLARED = 10000
DROP_SENT = 100


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _closed_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _files_under(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []


@pytest.fixture(autouse=True)
def _isolated_env(monkeypatch, tmp_path):
    """No test may reach the internet or the real user cache: point everything at tmp / loopback."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(cmu.DATA_ENV, raising=False)
    monkeypatch.setenv(cmu.URL_ENV, f"http://127.0.0.1:{_closed_port()}/subjects")


class _Server:
    def __init__(self, handler):
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    def url(self, prefix: str = "") -> str:
        return f"http://127.0.0.1:{self.port}{prefix}/subjects"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=SERVER_JOIN_S)


class _Quiet:
    def log_message(self, *args):  # keep pytest output clean
        pass


@pytest.fixture
def file_server(cmu_root):
    """Serves ../shared/data/cmu, so ``<url>/SS/SS_TT.amc`` mirrors the CMU layout; counts GETs."""
    hits: list[str] = []

    class Handler(_Quiet, http.server.SimpleHTTPRequestHandler):
        def do_GET(self):
            hits.append(self.path)
            super().do_GET()

    srv = _Server(functools.partial(Handler, directory=str(cmu_root)))
    srv.hits = hits
    yield srv
    srv.close()


@pytest.fixture
def fault_server():
    """``/drop/...``: headers promise 10000 bytes, 100 are sent, then the connection closes.
    ``/slow/...``: headers, then nothing until released (client read timeout)."""
    release = threading.Event()

    class Handler(_Quiet, http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(DROP_DECLARED))
            self.end_headers()
            if self.path.startswith("/drop/"):
                self.wfile.write(b"x" * DROP_SENT)
                self.wfile.flush()
            else:
                release.wait(SLOW_HOLD_S)
            self.close_connection = True

    srv = _Server(Handler)
    yield srv
    release.set()
    srv.close()


# --------------------------------------------------------------------------------------------------
# names


@pytest.mark.parametrize("name,expected", [
    ("07_01", ("07", "01")), ("127_03", ("127", "03")), ("135_04", ("135", "04")),
    ("16_11", ("16", "11")), ("02_10", ("02", "10")),
])
def test_parse_trial_name(name, expected):
    assert parse_trial_name(name) == expected


@pytest.mark.parametrize("name", [
    "7_1", "07_1", "7_01", "007_01", "1000_01", "07-01", "07_01 ", " 07_01", "07_01.amc", "0701",
    "00_01", "07_00", "07_001", "ab_cd", "", "07_", "_01", "07__01", "٠٧_٠١",
])
def test_parse_trial_name_invalid(name):
    with pytest.raises(InputError, match=re.escape(f"invalid CMU trial name {name!r}: expected SS_TT")):
        parse_trial_name(name)


def test_parse_trial_name_not_str():
    with pytest.raises(InputError, match=r"must be a str of the form SS_TT .* got int"):
        parse_trial_name(701)  # type: ignore[arg-type]
    assert issubclass(InputError, (MotionbaseError, ValueError))


def test_parse_subject():
    assert parse_subject("07") == "07"
    assert parse_subject("127") == "127"
    assert parse_subject(7) == "07"
    assert parse_subject(16) == "16"
    assert parse_subject(135) == "135"
    for bad in ("7", "007", "1000", "ab", "", "07_01", 0, -1, 1000):
        with pytest.raises(InputError, match=r"invalid CMU subject .*: expected SS \(2-3 digits"):
            parse_subject(bad)
    for bad in (True, 7.0, None):
        with pytest.raises(InputError, match=r"CMU subject must be a str of the form SS .* got"):
            parse_subject(bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# roots and URLs


def test_data_root_resolution(monkeypatch, tmp_path):
    assert data_root(tmp_path / "given") == tmp_path / "given"
    assert data_root("~/x") == tmp_path / "home" / "x"
    # environment is read at call time
    assert data_root() == tmp_path / "xdg" / "motionbase" / "cmu"
    monkeypatch.setenv(cmu.DATA_ENV, str(tmp_path / "env"))
    assert data_root() == tmp_path / "env"
    assert data_root(tmp_path / "given") == tmp_path / "given"  # the argument wins
    monkeypatch.setenv(cmu.DATA_ENV, "")
    assert data_root() == cache_root()


def test_cache_root_per_platform(monkeypatch, tmp_path):
    assert cache_root() == tmp_path / "xdg" / "motionbase" / "cmu"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # XDG: relative paths are invalid
    assert cache_root() == tmp_path / "home" / ".cache" / "motionbase" / "cmu"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_root() == tmp_path / "home" / ".cache" / "motionbase" / "cmu"
    monkeypatch.setattr(cmu.sys, "platform", "darwin")
    assert cache_root() == tmp_path / "home" / "Library" / "Caches" / "motionbase" / "cmu"
    monkeypatch.setattr(cmu.sys, "platform", "win32")
    monkeypatch.setenv("LOCALAPPDATA", str(tmp_path / "local"))
    assert cache_root() == tmp_path / "local" / "motionbase" / "cache" / "cmu"


def test_urls(monkeypatch):
    monkeypatch.delenv(cmu.URL_ENV)
    assert CMU_BASE_URL == "http://mocap.cs.cmu.edu/subjects"
    assert asf_url("16") == "http://mocap.cs.cmu.edu/subjects/16/16.asf"
    assert asf_url(7) == "http://mocap.cs.cmu.edu/subjects/07/07.asf"
    assert amc_url("16_11") == "http://mocap.cs.cmu.edu/subjects/16/16_11.amc"
    monkeypatch.setenv(cmu.URL_ENV, "http://mirror.example/cmu/subjects/")
    assert amc_url("127_03") == "http://mirror.example/cmu/subjects/127/127_03.amc"
    assert amc_url("127_03", base_url="http://arg.example/s") == "http://arg.example/s/127/127_03.amc"


# --------------------------------------------------------------------------------------------------
# local resolution


def test_trial_paths_local(cmu_root, file_server):
    asf, amc = trial_paths("16_11", root=cmu_root, download=False)
    assert asf == cmu_root / "subjects" / "16" / "16.asf" and asf.is_file()
    assert amc == cmu_root / "subjects" / "16" / "16_11.amc" and amc.is_file()
    assert subject_asf("135", root=cmu_root, download=False) == cmu_root / "subjects" / "135" / "135.asf"
    # present files never trigger a request, even with download allowed
    assert trial_paths("07_01", root=cmu_root, base_url=file_server.url())[1].name == "07_01.amc"
    assert file_server.hits == []


def test_trial_paths_from_env(monkeypatch, cmu_root):
    monkeypatch.setenv(cmu.DATA_ENV, str(cmu_root))
    asf, amc = trial_paths("07_01", download=False)
    assert asf == cmu_root / "subjects" / "07" / "07.asf"
    assert amc == cmu_root / "subjects" / "07" / "07_01.amc"


def test_missing_without_download(tmp_path):
    root = tmp_path / "empty"
    want = root / "subjects" / "16" / "16.asf"
    with pytest.raises(DataNotFoundError, match=re.escape(f"CMU file not found: {want}")) as e:
        trial_paths("16_11", root=root, download=False)
    assert "download=True" in str(e.value)
    # the default root is the cache; message names it once
    want = cache_root() / "subjects" / "16" / "16.asf"
    with pytest.raises(DataNotFoundError, match=re.escape(f"CMU file not found: {want};")):
        subject_asf("16", download=False)
    assert not root.exists()  # nothing created


def test_invalid_names_before_any_io(tmp_path):
    with pytest.raises(InputError, match="expected SS_TT"):
        trial_paths("16-11", root=tmp_path)
    with pytest.raises(InputError, match=r"expected SS \("):
        subject_asf("1", root=tmp_path)
    assert _files_under(tmp_path) == []


# --------------------------------------------------------------------------------------------------
# downloads


def test_download_trial_matches_originals(tmp_path, cmu_root, file_server):
    root = tmp_path / "dl"
    for name in ("16_11", "135_04"):  # LF and CRLF files: bytes must be kept as they are
        s = name.split("_")[0]
        asf, amc = trial_paths(name, root=root, base_url=file_server.url(), progress=False)
        assert asf == root / "subjects" / s / f"{s}.asf"
        assert amc == root / "subjects" / s / f"{name}.amc"
        assert _sha256(asf) == _sha256(cmu_root / "subjects" / s / f"{s}.asf")
        assert _sha256(amc) == _sha256(cmu_root / "subjects" / s / f"{name}.amc")
    assert b"\r\n" in (root / "subjects" / "135" / "135_04.amc").read_bytes()[:200]
    assert file_server.hits == ["/subjects/16/16.asf", "/subjects/16/16_11.amc",
                                "/subjects/135/135.asf", "/subjects/135/135_04.amc"]
    # nothing but the four files (no temp files)
    assert [p.relative_to(root).as_posix() for p in _files_under(root)] == [
        "subjects/135/135.asf", "subjects/135/135_04.amc", "subjects/16/16.asf", "subjects/16/16_11.amc"]
    # a second call finds them locally
    trial_paths("16_11", root=root, base_url=file_server.url())
    assert len(file_server.hits) == 4


def test_download_url_from_env(monkeypatch, tmp_path, cmu_root, file_server):
    monkeypatch.setenv(cmu.URL_ENV, file_server.url())
    monkeypatch.setenv(cmu.DATA_ENV, str(tmp_path / "envroot"))
    asf = subject_asf(7, progress=False)
    assert asf == tmp_path / "envroot" / "subjects" / "07" / "07.asf"
    assert _sha256(asf) == _sha256(cmu_root / "subjects" / "07" / "07.asf")


def test_unwritable_root_downloads_into_cache(tmp_path, cmu_root, file_server):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the root should be")
    asf, amc = trial_paths("16_11", root=blocker, base_url=file_server.url(), progress=False)
    assert asf == cache_root() / "subjects" / "16" / "16.asf"
    assert amc == cache_root() / "subjects" / "16" / "16_11.amc"
    assert _sha256(amc) == _sha256(cmu_root / "subjects" / "16" / "16_11.amc")
    # found in the cache afterwards without the network
    assert trial_paths("16_11", root=blocker, download=False) == (asf, amc)


def test_http_404(tmp_path, file_server):
    root = tmp_path / "r"
    url = file_server.url() + "/16/16_99.amc"
    with pytest.raises(DownloadError, match=re.escape(f"cannot download {url}: HTTP 404")):
        trial_paths("16_99", root=root, base_url=file_server.url(), progress=False)
    # the ASF came down before the AMC failed; no AMC and no temp file
    assert [p.name for p in _files_under(root)] == ["16.asf"]


def test_connection_dropped_mid_body(tmp_path, fault_server):
    root = tmp_path / "r"
    url = fault_server.url("/drop") + "/16/16.asf"
    with pytest.raises(DownloadError, match=re.escape(
            f"cannot download {url}: incomplete body, received {DROP_SENT} of {DROP_DECLARED} bytes")):
        subject_asf("16", root=root, base_url=fault_server.url("/drop"), progress=False)
    assert _files_under(tmp_path) == []
    assert not root.exists()  # the folders made for the download are gone too
    # an existing folder is kept, still without partial files
    (root / "subjects" / "16").mkdir(parents=True)
    with pytest.raises(DownloadError, match="incomplete body"):
        subject_asf("16", root=root, base_url=fault_server.url("/drop"), progress=False)
    assert _files_under(tmp_path) == [] and (root / "subjects" / "16").is_dir()


def test_read_timeout(tmp_path, fault_server):
    url = fault_server.url("/slow") + "/16/16.asf"
    with pytest.raises(DownloadError, match=re.escape(f"cannot download {url}: timed out")):
        subject_asf("16", root=tmp_path, base_url=fault_server.url("/slow"),
                    timeout=CLIENT_TIMEOUT_S, progress=False)
    assert _files_under(tmp_path) == []


def test_closed_port(tmp_path):
    base = f"http://127.0.0.1:{_closed_port()}/subjects"
    with pytest.raises(DownloadError, match=re.escape(f"cannot download {base}/16/16.asf: ") + r".*refused"):
        trial_paths("16_11", root=tmp_path, base_url=base, progress=False)
    assert _files_under(tmp_path) == []
    # the autouse fixture's env URL is a closed port as well: the default never leaves the machine
    with pytest.raises(DownloadError, match=r"cannot download http://127\.0\.0\.1:\d+/subjects/16/16\.asf"):
        subject_asf("16", root=tmp_path)
    assert issubclass(DownloadError, OSError)


def test_bad_url_scheme(tmp_path):
    with pytest.raises(DownloadError, match=r"cannot download nope://x/16/16\.asf: unknown url type"):
        subject_asf("16", root=tmp_path, base_url="nope://x")
    assert _files_under(tmp_path) == []


def test_download_file_unwritable_destination(tmp_path, file_server):
    blocker = tmp_path / "f"
    blocker.write_text("x")
    with pytest.raises(DownloadError, match=r"cannot download .*16\.asf: cannot write into .*f[/\\]sub"):
        download_file(file_server.url() + "/16/16.asf", blocker / "sub" / "16.asf", progress=False)
    assert file_server.hits == []


class _FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_only_on_a_terminal(monkeypatch, tmp_path, file_server, capsys):
    url = file_server.url() + "/16/16.asf"
    download_file(url, tmp_path / "a.asf")  # stderr is not a terminal under pytest: no bar
    assert capsys.readouterr().err == ""
    fake = _FakeTty()
    monkeypatch.setattr(sys, "stderr", fake)
    download_file(url, tmp_path / "b.asf", progress=False)
    assert fake.getvalue() == ""
    download_file(url, tmp_path / "c.asf", progress=True)
    assert "c.asf" in fake.getvalue()  # tqdm drew its bar with the file name
    assert _sha256(tmp_path / "a.asf") == _sha256(tmp_path / "c.asf")
