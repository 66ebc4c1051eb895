"""A session full of script payloads, opened in the dashboard in a real headless Chromium: nothing
runs, no element from a payload appears, the text is shown as written (issue 12, "Escaping")."""

import shutil
import time
from pathlib import Path

import pytest
import yaml

from legcap.devtools.background import BackgroundReplay

pytestmark = pytest.mark.browser

#: A folder name cannot hold "/", so the closing tag inside srcdoc is an entity the iframe would
#: decode; markdown syntax (a javascript: link) rides along.
FOLDER = (
    "x<iframe srcdoc=\"<script>parent.__pwned='folder'<&#47;script>\">"
    "<img src=x onerror=\"window.__pwned='folder-img'\">[link](javascript:alert(1))"
)
FIELD = (
    "<script>window.__pwned='field'</script>"
    "<iframe srcdoc=\"<script>parent.__pwned='field-iframe'</script>\"></iframe>"
    "<img src=x onerror=\"window.__pwned='field-img'\"> **bold** <b>b</b>"
)


def _hostile_session(simulated_session: Path, tmp_path: Path) -> Path:
    """A copy of the shared session in a folder named FOLDER, every metadata field FIELD."""
    folder = Path(shutil.copytree(simulated_session, tmp_path / FOLDER))
    doc = yaml.safe_load((folder / "session.yaml").read_text())
    for sensor in doc["sensors"].values():
        sensor["device_tag"] = FIELD
    doc["recording"].update(source=FIELD, subject={"id": FIELD, "notes": FIELD})
    doc["events"] = [{"t_s": 1.0, "kind": "marker", "label": FIELD}]
    doc["calibrations"] = [
        {
            "mounting": {seg: [1.0, 0.0, 0.0, 0.0] for seg in doc["sensors"]},
            "standing_s": [0.5, 3.5], "functional_s": [5.0, 15.0], "forward_from": FIELD,
            "note": FIELD,
        }
    ]  # fmt: skip
    (folder / "session.yaml").write_text(yaml.safe_dump(doc, allow_unicode=True))
    return folder


def test_script_payloads_in_a_session_are_shown_as_text_and_never_run(
    browser, simulated_session, tmp_path
):
    session = _hostile_session(simulated_session, tmp_path)
    with BackgroundReplay(session) as bg:
        # a browser's value quoted in a refusal ("expected a number, got …") is shown too
        bg.served.dashboard.parameters.set_length("thigh", "left", FIELD)
        page = browser.new_page()
        dialogs: list[str] = []
        page.on("dialog", lambda dialog: (dialogs.append(dialog.message), dialog.dismiss()))
        page.goto(bg.served.url())
        page.get_by_text("legcap", exact=False).first.wait_for(timeout=60_000)
        page.get_by_role("tab", name="Guided session").click()
        page.get_by_text("Last refused/clamped values", exact=False).wait_for(timeout=60_000)
        time.sleep(1.0)  # the text panels refresh at 2 Hz: the payloads have had their chance
        text = page.inner_text("body")
        assert page.evaluate("window.__pwned") is None
        assert dialogs == []
        assert page.locator("iframe").count() == 0
        assert page.locator("img[src='x']").count() == 0
        assert page.locator("b", has_text="b").count() == 0
        assert f"replay of {FOLDER}" in text  # the banner and the Source line, literally
        assert text.count(FOLDER) >= 2
        assert "got '<script>window.__pwned=\\'field\\'</script><iframe srcdoc=" in text
        page.close()
