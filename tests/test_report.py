"""``annotate report``: the run page of a real run, checked as HTML and in a real headless Chromium."""

from __future__ import annotations

import html.parser
import json
import os
from pathlib import Path

import pytest

from annotate.cli import main
from annotate.visual.report import reason_key
from manifests.parquet_io import read_latest

CHROMIUM = Path(os.environ.get("ANNOTATE_CHROMIUM", "/usr/bin/chromium"))
#: Flags for a headless Chromium on a machine with no network and no GPU, run as root.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]  # fmt: skip
VIEWPORT = {"width": 1400, "height": 1500}


class _Page(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.srcs: list[str] = []
        self.ids: list[str] = []
        self.radios = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.srcs.append(a["src"])
        if tag == "section":
            self.ids.append(a["id"])
        if tag == "input" and a.get("type") == "radio":
            self.radios += 1


@pytest.fixture(scope="module")
def report(tiny_run, tmp_path_factory) -> Path:
    workdir, gt = tiny_run
    out = tmp_path_factory.mktemp("report") / "report.html"
    assert main(["-q", "report", str(workdir), "--out", str(out), "--gt", str(gt)]) == 0
    return out


def test_reason_keys():
    assert (
        reason_key({"status": "rejected", "reason_code": "prefilter.shot_cut", "reason": "x"}) == "prefilter.shot_cut"
    )
    assert reason_key({"status": "rejected", "reason": "check registered_ratio failed: 0.4167"}) == (
        "check registered_ratio failed: #"
    )
    assert reason_key({"status": "failed", "error_type": "MediaNotFound", "reason": None}) == "failed: MediaNotFound"


@pytest.mark.slow
def test_report_shows_the_funnel_and_every_clip(tiny_run, report):
    workdir, _ = tiny_run
    text = report.read_text()
    page = _Page()
    page.feed(text)
    assert page.ids == ["clip-static-orbit", "clip-textureless"]
    assert page.radios == 2  # good / bad for the one clip with quality features
    for src in page.srcs:
        assert not Path(src).is_absolute() and (report.parent / src).is_file(), src
    (sfm_rej,) = [r for r in read_latest(workdir, "sfm").to_pylist() if r["status"] == "rejected"]
    registered = len(json.loads((workdir / sfm_rej["artifact_dir"] / "scene" / "image_names.json").read_text()))
    # index cards; the accepted clip's 6 thumbnails, depth and mask; the frames sfm registered of the other
    assert len(page.srcs) == 2 + (6 + 2) + min(6, registered)
    assert "<td>sfm</td><td>2</td>" in text and reason_key(sfm_rej).replace("#", "") in text.replace("#", "")
    assert "Against ground truth" in text and "AUC@3" in text and "fused within 1%" in text
    assert "top view" in text and "side view" in text and "classifier votes" in text


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} is absent: install Debian's chromium package")
def test_report_in_headless_chromium(report, tmp_path):
    """No console error, every image decoded, the funnel and every clip's index card on the first
    screen, and the label buttons filling the box and the download."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    errors: list[str] = []
    failed: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT, accept_downloads=True)
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: failed.append(r.url))
            page.goto(report.as_uri(), wait_until="load")
            n_images = page.evaluate("document.images.length")
            broken = page.evaluate(
                "Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src)"
            )
            assert n_images >= 14 and broken == [] and failed == [], (broken, failed)
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 20_000
            for selector in ("h2:text('Funnel')", "table >> nth=0", ".card >> nth=0", ".card >> nth=-1"):
                box = page.locator(selector).bounding_box()
                assert box is not None and box["y"] + box["height"] <= VIEWPORT["height"], selector
            assert page.locator(".card").count() == 2
            page.locator("input.label[value='1']").check()
            assert page.input_value("#labels").splitlines()[1].endswith(",1")
            with page.expect_download() as got:
                page.click("#download")
            csv = Path(got.value.path()).read_text().splitlines()
            assert csv[0] == "clip_id,label" and csv[1].endswith(",1") and len(csv) == 2
        finally:
            browser.close()
    assert errors == []
