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
def test_every_figure_is_a_png_and_on_request_a_vector_pdf(study, tmp_path, capsys):
    for name in FIGURES:
        png = study / "figures" / f"{name}.png"
        assert png_dpi(png) >= 199.0, name
        assert 10_000 < png.stat().st_size < 800_000, (name, png.stat().st_size)
    assert (study / "figures" / "time_space.png").stat().st_size < 500_000
    assert not list((study / "figures").glob("*.pdf"))  # PDF copies only when asked
    copy = tmp_path / "study"
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns(".lock"))
    assert main(["analyze", str(copy), "--pdf"]) == 0
    assert "unchanged since" not in capsys.readouterr().out  # other options: analysed again
    for name in FIGURES:
        pdf = copy / "figures" / f"{name}.pdf"
        assert pdf.stat().st_size < 800_000, name
        assert pdf_path_operators(pdf) > 50, name  # axes, ticks and lines are vectors


@pytest.mark.sumo
def test_analyze_of_an_unchanged_study_does_nothing_and_says_so(study, tmp_path, capsys):
    copy = tmp_path / "study"
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns(".lock"))
    assert main(["analyze", str(copy)]) == 0  # recomputed: the study's own analysis read them
    capsys.readouterr()
    written = {p: p.stat().st_mtime_ns for p in copy.rglob("*") if p.is_file()}
    assert main(["analyze", str(copy)]) == 0
    out = capsys.readouterr().out
    assert "unchanged since its analysis" in out and f"report: {copy / 'report.md'}" in out
    assert {p: p.stat().st_mtime_ns for p in copy.rglob("*") if p.is_file()} == written
    for change in (
        lambda: (copy / "figures" / "boxplots.png").unlink(),  # an output gone
        lambda: (copy / "report.md").write_text("edited"),  # an output edited
        lambda: (copy / "analysis.json").write_text("{"),  # a damaged stamp
        lambda: _edit_metric(copy / "runs" / "01-manual" / "metrics.json"),  # an input
    ):
        change()
        assert main(["analyze", str(copy)]) == 0
        assert "unchanged since" not in capsys.readouterr().out
        assert (copy / "figures" / "boxplots.png").exists()
    assert main(["analyze", str(copy), "--force"]) == 0
    assert "unchanged since" not in capsys.readouterr().out


def _edit_metric(path: Path) -> None:
    """The same size, another value: the stamp hashes small files, not only their size."""
    text = path.read_text()
    path.write_text(text.replace('"teleports": 0', '"teleports": 1', 1))
    assert path.read_text() != text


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


def test_the_distributions_are_scipy_stats_own():
    """The tests' p-values and intervals from scipy.special equal scipy.stats' (whose
    import costs the analysis a second)."""
    from hsc_cosim.analysis.stats import binomial_ci, poisson_ci, t_quantile, t_two_sided_p

    for df in (1, 5, 23, 479):
        for t in (0.0, 0.41, 2.2, 5.39, 40.0):
            assert t_two_sided_p(t, df) == pytest.approx(2 * sps.t.sf(t, df), rel=1e-12)
        assert t_quantile(0.975, df) == pytest.approx(sps.t.ppf(0.975, df), rel=1e-12)
    for k, n in ((1, 24), (9, 24), (23, 24), (78, 480)):
        lo, hi = sps.beta.ppf(0.025, k, n - k + 1), sps.beta.ppf(0.975, k + 1, n - k)
        assert binomial_ci(k, n) == pytest.approx((lo, hi), rel=1e-12)
    for k in (1, 10, 126):
        lo, hi = sps.chi2.ppf(0.025, 2 * k) / 2, sps.chi2.ppf(0.975, 2 * k + 2) / 2
        assert poisson_ci(k) == pytest.approx((lo, hi), rel=1e-12)
    a = [True] * 6 + [False] * 2 + [True] * 3 + [False] * 13
    b = [False] * 6 + [True] * 2 + [True] * 3 + [False] * 13
    chi2 = (abs(6 - 2) - 1) ** 2 / 8
    assert mcnemar(a, b).pvalue == pytest.approx(sps.chi2.sf(chi2, 1), rel=1e-12)
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=24), rng.normal(size=24)
    assert paired_t(x, y).pvalue == pytest.approx(sps.ttest_rel(x, y).pvalue, rel=1e-12)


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
