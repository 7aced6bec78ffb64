"""``report.html`` in a real browser: Debian's Chromium, headless (skipped when it is not installed).

The report of a sample log (``samara run`` then ``samara report``) is opened by a small wrapper
page (the report itself has no script) that lists, from inside the browser, every image's load
state and natural size and every in-page link's target; the report is also opened directly with
Chromium's console logged to stderr (any console message — a failed resource, a blocked load —
is an error, since the page runs no script), and screenshotted.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")

WRAPPER = """<!DOCTYPE html><html><body><pre id="out">pending</pre>
<iframe id="f" src="%s" width="1200" height="900"></iframe>
<script>
document.getElementById('f').addEventListener('load', function () {
  var d = this.contentDocument, res = {images: [], links: []};
  for (const im of d.images) res.images.push({src: im.getAttribute('src').slice(0, 80), complete: im.complete,
    natural: [im.naturalWidth, im.naturalHeight], said: [+im.getAttribute('width'), +im.getAttribute('height')]});
  for (const a of d.querySelectorAll('a[href]')) {
    var h = a.getAttribute('href');
    res.links.push({href: h, ok: h.charAt(0) === '#' ? !!d.getElementById(h.slice(1)) : null});
  }
  document.getElementById('out').textContent = 'RESULT' + JSON.stringify(res) + 'END';
});
</script></body></html>
"""


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-extensions", f"--user-data-dir={tmp / 'profile'}", "--enable-logging=stderr", "--v=0", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


class Imgs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.srcs: list[str] = []
        self.hrefs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "img" and a.get("src"):
            self.srcs.append(str(a["src"]))
        if tag == "a" and a.get("href"):
            self.hrefs.append(str(a["href"]))


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("browser") / "3211_right_ccw"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    stem = "3211_right_ccw"
    subprocess.run([sys.executable, "-m", "samara_cli", "run", str(SAMPLES / f"{stem}.trc"), "--inputs",
                    str(SAMPLES / f"{stem}.inputs.csv"), "--vehicle", str(SAMPLES / "vehicle.toml"), "-o",
                    str(folder), "--quiet"], check=True, cwd=REPO, env=env, capture_output=True)
    subprocess.run([sys.executable, "-m", "samara_cli", "report", str(folder)], check=True, cwd=REPO, env=env,
                   capture_output=True)
    return folder / "report.html"


def test_every_image_loads_at_the_size_it_says_and_every_link_resolves(report: Path, tmp_path: Path) -> None:
    wrap = report.parent.parent / "wrap.html"
    wrap.write_text(WRAPPER % f"{report.parent.name}/report.html", encoding="utf-8")
    got = chromium(tmp_path, "--allow-file-access-from-files", "--virtual-time-budget=10000", "--dump-dom",
                   wrap.as_uri())
    m = re.search(r"RESULT(.*?)END", got.stdout, re.S)
    assert m, got.stderr[-2000:]
    res = json.loads(m.group(1))
    page = Imgs()
    page.feed(report.read_text(encoding="utf-8"))
    assert len(res["images"]) == len(page.srcs) >= 8
    for im in res["images"]:
        assert im["complete"] and im["natural"][0] > 0, im            # loaded, not broken
        assert im["natural"] == im["said"], im                        # the size the page says
    assert res["links"] and all(link["ok"] for link in res["links"] if link["ok"] is not None), res["links"]
    assert all(h.startswith("#") for h in page.hrefs)                 # no link leaves the page


def test_no_console_error_and_a_screenshot(report: Path, tmp_path: Path) -> None:
    shot = tmp_path / "report.png"
    got = chromium(tmp_path, "--hide-scrollbars", "--window-size=1200,900", f"--screenshot={shot}", report.as_uri())
    console = [ln for ln in got.stderr.splitlines() if ":CONSOLE" in ln or "ERR_FILE_NOT_FOUND" in ln
               or "Not allowed to load" in ln]
    assert console == [], console
    assert shot.is_file()
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")) == (1200, 900)
    keep = os.environ.get("SAMARA_KEEP_SCREENSHOT")
    if keep:
        shutil.copy(shot, keep)
