"""report.html of run, evaluate, campaign and replay: self-contained, and loaded in a real headless browser
(Debian's chromium) with no missing resource and no script error."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest
from browser import check_page, chromium

from sitl_bridge.cli import main
from sitl_bridge.report_html import markdown_to_html, render_html, write_html_report

REPO = Path(__file__).resolve().parents[1]
FLIGHTS = REPO.parent / "shared" / "flights"
needs_browser = pytest.mark.skipif(chromium() is None, reason="no /usr/bin/chromium (apt-get install chromium)")

# a 1x1 PNG
PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8DwHwAFBQIAX8jx0gAAAABJRU5ErkJggg=="
)


def test_markdown_tables_lists_figures_and_escaping(tmp_path) -> None:
    (tmp_path / "fig.png").write_bytes(PNG)
    md = "\n".join([
        "# Title <script>alert(1)</script>",
        "",
        "A paragraph with `code <b>`, **bold** and a [link](https://example.org).",
        "",
        "| controller | ITAE |",
        "|---|---|",
        "| adrc-b12 | 9.03 |",
        "",
        "- one item",
        "- [fig.png](fig.png): the caption",
        "- [gone.png](gone.png): a figure that is not there",
    ])  # fmt: skip
    embedded: set[Path] = set()
    body = markdown_to_html(md, tmp_path, embedded)
    assert "<script>" not in body and "&lt;script&gt;" in body
    assert "<code>code &lt;b&gt;</code>" in body and "<strong>bold</strong>" in body
    assert '<a href="https://example.org">link</a>' in body
    flat = body.replace("\n", "")
    assert "<table><thead><tr><th>controller</th><th>ITAE</th></tr></thead><tbody><tr><td>adrc-b12</td><td>9.03</td>" in flat
    assert body.count("<img ") == 1 and "data:image/png;base64," + base64.b64encode(PNG).decode() in body
    assert embedded == {(tmp_path / "fig.png").resolve()}
    assert "gone.png" in body and 'src="gone.png"' not in body  # a missing figure stays a link, never a broken image
    page = render_html("t", md, tmp_path, [(tmp_path / "fig.png", "again")])
    assert page.count("<img ") == 1  # a figure the text embedded is not repeated
    assert not re.search(r"""(src|href)=["'](?!data:|https://example.org|#|gone.png)""", page)


def test_write_is_atomic_and_leaves_no_temp(tmp_path) -> None:
    p = write_html_report(tmp_path / "report.html", "t", "# x\n")
    assert p.read_text().startswith("<!DOCTYPE html>") and not list(tmp_path.glob(".*.tmp"))


def _assert_loads_clean(path: Path, min_images: int, min_tables: int = 1) -> None:
    check = check_page(path)
    assert not check.problems, check.problems
    assert check.images >= min_images and check.tables >= min_tables, (check.images, check.tables)
    text = path.read_text()
    assert not re.search(r"""<(img|script|link)[^>]+(src|href)=["'](?!data:)""", text)  # nothing from elsewhere


@needs_browser
def test_the_browser_check_catches_a_broken_page(tmp_path) -> None:
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body><img src="missing.png"><script>throw new Error("boom")</script></body></html>')
    problems = " ".join(check_page(bad).problems)
    assert "ERR_FILE_NOT_FOUND" in problems and "boom" in problems and "did not load" in problems


@needs_browser
def test_run_report_html_in_a_browser(tmp_path) -> None:
    assert main(["run", "paper-gust", "--controller", "adrc", "--out", str(tmp_path)]) == 0
    _assert_loads_clean(tmp_path / "report.html", 1)
    summary = json.loads((tmp_path / "summary.json").read_text())
    text = (tmp_path / "report.html").read_text()
    assert f"{summary['paper_metrics']['pitch']['itae']:.3f}" in text  # the numbers of summary.json


@needs_browser
def test_evaluate_report_html_in_a_browser(tmp_path) -> None:
    from sitl_bridge.evaluation.executors import LocalExecutor
    from sitl_bridge.evaluation.report import write_report
    from sitl_bridge.evaluation.suite import SuiteSpec, run_suite

    spec = SuiteSpec("html", scenarios=("paper-step", "paper-gust"), mpc_b=(12.0, 13.0), adrc_b=(12.0, 13.0), grid_b=2,
                     grid_wc=2, refine=False, duration_s=2.5)  # fmt: skip
    result = run_suite(spec, LocalExecutor(1))
    write_report(result, tmp_path)
    figures = len(list(tmp_path.glob("fig*.png")))
    assert figures >= 6
    _assert_loads_clean(tmp_path / "report.html", figures, 4)


@needs_browser
def test_campaign_report_html_in_a_browser(tmp_path) -> None:
    from sitl_bridge.evaluation.campaign import campaign_from_dict, run_campaign
    from sitl_bridge.evaluation.campaign_report import write_campaign_report

    spec = campaign_from_dict({"name": "html", "runs": 3, "seed": 3, "duration_s": 0.6, "controllers": ["adrc-b12", "pid"],
                               "bootstrap": 100}, "<memory>")  # fmt: skip
    write_campaign_report(run_campaign(spec, tmp_path))
    _assert_loads_clean(tmp_path / "report.html", 3, 3)


@needs_browser
def test_replay_report_html_in_a_browser(tmp_path) -> None:
    log = FLIGHTS / "px4-sitl-takeoff-hover-rtl.ulg"
    if not log.is_file():
        pytest.skip(f"recorded flight {log} not available")
    assert main(["replay", str(log), "--controller", "adrc", "--out", str(tmp_path)]) == 0
    _assert_loads_clean(tmp_path / "report.html", 3, 2)
