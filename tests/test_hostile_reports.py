"""Reports behind the token (GET /reports/<name>): only a bare child of the data folder's
sessions/ is ever answered, a viewer gets only the session the dashboard shows, and nothing is
written into a session folder."""

import http.client
import os
from pathlib import Path

import pytest
from sessions_data import BROKEN, SESSIONS, make_data_folder

from legcap.dashboard.access import OPERATOR, SECURITY_HEADERS, VIEWER
from legcap.dashboard.context import DashboardContext
from legcap.dashboard.reports import ReportPages
from legcap.datafolder import DataFolder
from legcap.devtools.background import BackgroundReplay

NAME = SESSIONS[0][0]


def _contents(folder: Path) -> dict[str, bytes]:
    """Every file directly in `folder` (a session folder holds no sub-folders here)."""
    return {f.name: f.read_bytes() for f in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    root = make_data_folder(tmp_path_factory.mktemp("reports") / "data")
    (root / "secret.html").write_text("<p>not a report</p>")
    (root / "sessions" / ".hidden").mkdir()
    (root / "sessions" / ".hidden" / "session.yaml").write_text("format: x\n")
    outside = root.parent / "outside"
    outside.mkdir()
    for f in (root / "sessions" / NAME).iterdir():
        (outside / f.name).write_bytes(f.read_bytes())
    os.symlink(outside, root / "sessions" / "linked")  # a session folder that is elsewhere
    # a link to a sibling: the index lists it as broken, so its report is not served either
    os.symlink(root / "sessions" / NAME, root / "sessions" / "sibling")
    return root


@pytest.fixture(scope="module")
def pages(data) -> ReportPages:
    context = DashboardContext("test", data=DataFolder(data), session_path=data / "sessions" / NAME)
    return ReportPages(lambda: context)


HOSTILE = [
    "/reports/",
    "/reports/..",
    "/reports/%2e%2e",
    "/reports/%2E%2E/secret.html",
    "/reports/../secret.html",
    "/reports/..%2fsecret.html",
    "/reports/%2e%2e%2fsecret.html",
    f"/reports/{NAME.replace(' ', '%20')}/session.yaml",
    f"/reports/{NAME.replace(' ', '%20')}%2fsession.yaml",
    "/reports/%00",
    f"/reports/{NAME.replace(' ', '%20')}%00",
    "/reports/" + "a" * 5000,
    "/reports/" + "%61" * 150,
    "/reports/.hidden",
    "/reports/linked",
    "/reports/sibling",
    "/reports/%ff%fe",
    "/reports/no-such-session",
    "/reports/%5c..%5csecret.html",
]


@pytest.mark.parametrize("path", HOSTILE)
def test_a_name_that_is_not_a_bare_child_of_sessions_is_404(pages, path):
    status, page = pages.answer(path, OPERATOR)
    assert status == 404
    assert "not a report" not in page and "format" not in page


def test_an_operator_gets_any_sessions_report_a_viewer_only_the_shown_one(pages, data):
    before = _contents(data / "sessions" / NAME)
    status, page = pages.answer(f"/reports/{NAME.replace(' ', '%20')}", OPERATOR)
    assert status == 200 and page.startswith("<!DOCTYPE html>") and NAME in page
    assert _contents(data / "sessions" / NAME) == before  # nothing written into the session
    assert (data / "reports" / f"{NAME}.html").read_text() == page  # kept in the data folder
    assert pages.answer(f"/reports/{NAME}", VIEWER)[0] == 200  # the session the dashboard shows
    other = SESSIONS[1][0]
    assert pages.answer(f"/reports/{other}", VIEWER)[0] == 404
    assert pages.answer(f"/reports/{other}", OPERATOR)[0] == 200
    assert pages.answer(f"/reports/{NAME}", "nobody")[0] == 404


def test_a_session_that_cannot_be_read_is_a_small_escaped_error_page_not_a_traceback(pages):
    status, page = pages.answer(f"/reports/{BROKEN}", OPERATOR)
    assert status == 500
    assert "could not be built" in page and "Traceback" not in page
    assert "<script" not in page


def test_a_kept_report_is_built_again_once_its_session_changed(pages, data):
    name = SESSIONS[2][0]
    pages.answer(f"/reports/{name}", OPERATOR)
    kept = data / "reports" / f"{name}.html"
    kept.write_text("<p>stale</p>")
    old = (data / "sessions" / name / "session.yaml").stat().st_mtime - 10
    os.utime(kept, (old, old))
    status, page = pages.answer(f"/reports/{name}", OPERATOR)
    assert status == 200 and "stale" not in page


def _get(port: int, path: str, cookie: str | None = None) -> http.client.HTTPResponse:
    con = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    con.putrequest(
        "GET", path, skip_host=True, skip_accept_encoding=True
    )  # the path is sent as it is
    con.putheader("Host", f"127.0.0.1:{port}")
    if cookie:
        con.putheader("Cookie", cookie)
    con.endheaders()
    try:
        response = con.getresponse()
        response.read()
    finally:
        con.close()
    return response


def _cookie(port: int, token: str) -> str:
    response = _get(port, f"/?token={token}")
    assert response.status == 303
    return response.getheader("Set-Cookie").split(";")[0]


def test_through_the_proxy_reports_need_the_token_and_never_leave_sessions(data):
    with BackgroundReplay(data / "sessions" / NAME, data=DataFolder(data)) as bg:
        served = bg.served
        port = served.proxy.port
        assert _get(port, f"/reports/{NAME.replace(' ', '%20')}").status == 401
        operator = _cookie(port, served.tokens.operator)
        viewer = _cookie(port, served.tokens.viewer)
        response = _get(port, f"/reports/{NAME.replace(' ', '%20')}", operator)
        assert response.status == 200
        assert response.getheader("Content-Type") == "text/html; charset=utf-8"
        for name, value in SECURITY_HEADERS.items():
            assert response.getheader(name) == value
        for path in ("/reports/../secret.html", "/reports/%2e%2e%2fsecret.html", "/reports/%00"):
            assert _get(port, path, operator).status == 404, path
        # This replay was started from the command line, not opened from the data folder.
        assert _get(port, f"/reports/{NAME.replace(' ', '%20')}", viewer).status == 404
        assert bg.pipeline.frames > 0
