"""The study report as a reader gets it: figures as files, and report.html in a real browser."""

import re
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hsc_cosim.analysis.stats import holm, mcnemar, mean_ci, paired_t
from scipy import stats as sps

from hsc_cosim.cli import main
from tests.conftest import RING_YAML

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FIGURES = (
    "participant_signals",
    "neighbour_speeds",
    "boxplots",
    "gap_after_failure",
    "min_gap_after_failure",
    "time_space",
)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "study"
    args = ["study", str(RING_YAML), "--participants", "3", "--workers", "2", "--out", str(out)]
    assert main(args) == 0
    return out


def png_dpi(path: Path) -> float:
    """Dots per inch from a PNG's pHYs chunk (0 without one)."""
    data = path.read_bytes()
    i = data.find(b"pHYs")
    if i < 0:
        return 0.0
    x_per_m, _, unit = struct.unpack(">IIB", data[i + 4 : i + 13])
    return x_per_m * 0.0254 if unit == 1 else 0.0


def pdf_path_operators(path: Path) -> int:
    """Vector drawing operators (moveto, lineto, curveto, rectangle) in a PDF's streams."""
    count = 0
    for raw in re.findall(rb"stream\r?\n(.*?)\r?\nendstream", path.read_bytes(), re.S):
        try:
            text = zlib.decompress(raw)
        except zlib.error:
            continue  # an embedded image or font
        count += len(re.findall(rb"(?:^|\s)(?:[-\d.]+\s+){2}(?:m|l)\b", text))
        count += len(re.findall(rb"(?:^|\s)(?:[-\d.]+\s+){4}re\b", text))
    return count


@pytest.mark.sumo
def test_every_figure_is_a_png_and_a_vector_pdf(study):
    for name in FIGURES:
        png, pdf = study / "figures" / f"{name}.png", study / "figures" / f"{name}.pdf"
        assert png_dpi(png) >= 199.0, name
        assert 10_000 < png.stat().st_size < 800_000, (name, png.stat().st_size)
        assert pdf.stat().st_size < 800_000, name
        assert pdf_path_operators(pdf) > 50, name  # axes, ticks and lines are vectors
    assert (study / "figures" / "time_space.png").stat().st_size < 500_000


@pytest.mark.sumo
def test_report_says_how_to_rerun_and_reads_like_a_paper(study):
    text = (study / "report.md").read_text()
    assert text.startswith("# ring: 3 participants x 3 conditions")
    for needle in (
        "## Provenance",
        "**Command**: `hsc-cosim study",
        "**Commit**:",
        "**Machine**:",
        "SHA-256",
        "population seed 1",
        "## Definitions",
        "Holm",
        "d_z",
        "95 % CI",
        "## Appendix: the resolved scenario",
        "Acceptance (Van der Laan)",
    ):
        assert needle in text, needle
    # Stern et al.'s measures: every session against its participant's manual session
    stern = text.split("## Stern et al.'s measures", 1)[1].split("\n## ", 1)[0]
    assert "`manual` session" in stern
    rows = {
        line.split("|")[1].strip(): line for line in stern.splitlines() if line.startswith("| ")
    }
    assert {"manual", "haptic", "automated"} <= set(rows)
    assert "n = 3" in rows["automated"] and "95 % CI" in rows["automated"]
    stats = pd.read_csv(study / "stats.csv")
    assert (stats["abs_statistic"].dropna() >= 0).all()
    assert (stats["pvalue_holm"].dropna() >= stats["pvalue"].dropna() - 1e-12).all()
    # the appendix is a scenario the tool loads, so the study can be rerun from the report
    appendix = text.split("```json\n", 1)[1].split("\n```", 1)[0]
    again = study.parent / "scenario.json"
    again.write_text(appendix)
    from hsc_cosim.scenario.load import load_scenario

    assert load_scenario(again).model_dump() == load_scenario(RING_YAML).model_dump()


@pytest.mark.sumo
def test_report_html_renders_with_every_figure_in_a_browser(study):
    from playwright.sync_api import sync_playwright

    assert CHROMIUM, "Chromium is needed (make installs Debian's chromium)"
    page_file = study / "report.html"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
            ],
        )
        try:
            page = browser.new_page()
            page.goto(page_file.as_uri())
            images = page.evaluate(
                "Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])"
            )
            title = page.title()
            tables = page.locator("table").count()
            shot = page.screenshot(full_page=False)
        finally:
            browser.close()
    assert title.startswith("ring: 3 participants")
    assert sorted(alt for alt, _, _ in images) == sorted(FIGURES)
    assert all(done and width > 500 for _, done, width in images), images
    assert tables >= 3  # metrics, events, comparisons
    assert len(shot) > 20_000  # a rendered page, not a blank one


def test_paired_t_effect_size_and_interval():
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 1.0, 24), rng.normal(0.4, 1.0, 24)
    res = paired_t(a, b)
    d = a - b
    assert res.statistic == pytest.approx(sps.ttest_rel(a, b).statistic)
    assert res.effect == pytest.approx(d.mean() / d.std(ddof=1))
    ci = sps.ttest_rel(a, b).confidence_interval(0.95)
    assert res.ci == pytest.approx((ci.low, ci.high))
    assert mean_ci(d) == pytest.approx((ci.low, ci.high))


def test_mcnemar_odds_ratio_of_discordant_pairs():
    a = [True] * 6 + [False] * 2 + [True] * 3 + [False] * 13
    b = [False] * 6 + [True] * 2 + [True] * 3 + [False] * 13
    res = mcnemar(a, b)
    assert res.effect == pytest.approx(6 / 2) and res.diff == 8
    assert res.statistic == pytest.approx((abs(6 - 2) - 1) ** 2 / 8)
    assert mcnemar([True, False], [False, False]).effect == np.inf


def test_holm_adjustment():
    p = [0.01, 0.04, 0.03, np.nan, 0.5]
    adjusted = holm(p)
    assert adjusted[[0, 1, 2, 4]] == pytest.approx([0.04, 0.09, 0.09, 0.5])
    assert np.isnan(adjusted[3])
    assert (holm([0.9, 0.8]) <= 1.0).all()


@pytest.mark.sumo
def test_no_stale_figure_outlives_an_analysis_that_cannot_draw_it(study, tmp_path):
    copy = tmp_path / "study"
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns(".lock"))
    for run in (copy / "runs").iterdir():
        (run / "run.json").unlink()  # no session is complete any more
    assert main(["analyze", str(copy)]) == 0
    assert not list((copy / "figures").glob("*.png")) and not list((copy / "figures").glob("*.pdf"))
    assert "0 sessions complete, 9 failed" in (copy / "report.md").read_text()
