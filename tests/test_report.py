"""``hilbench report``: one self-contained HTML page of a paper run, its Markdown and JUnit XML.

One short paper run (3 s after the step) per module, through the CLI; the report of it
through the CLI. The oracles are the paper JSON's own figures, judged here against the
criteria by hand (``<``, as the paper states them), the PNG signature, and the parsers of
the standard library (html.parser, xml.etree).
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hilbench.cli import main
from hilbench.paper import PAPER_CASES

pytestmark = pytest.mark.slow

PNG = b"\x89PNG\r\n\x1a\n"
NAMES = [c.name for c in PAPER_CASES]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    run = out / "paper"
    assert main(["paper", "--out", str(run), "--duration", "3", "--jobs", "2", "--no-plot"]) == 0
    md, xml = out / "ci" / "report.md", out / "ci" / "junit.xml"
    assert main(["report", str(run), "--markdown", str(md), "--junit", str(xml)]) == 0
    data = json.loads((run / "paper.json").read_text())
    return run, data, run / "report.html", md, xml


class _Page(HTMLParser):
    """The page's images, Table I's rows (cells with their classes), and every URL."""

    def __init__(self):
        super().__init__()
        self.imgs, self.urls, self.rows = [], [], []
        self._table = None
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("src", "href"):
            if key in a:
                self.urls.append(a[key])
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        if tag == "table":
            self._table = a.get("id")
        if self._table == "table1" and tag == "tr":
            self.rows.append([])
        if self._table == "table1" and tag == "td":
            self._cell = [a.get("class", ""), ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.rows[-1].append(tuple(self._cell))
            self._cell = None
        if tag == "table":
            self._table = None


def _page(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text())
    page.close()
    return page


def _fails(data) -> set[tuple[str, str]]:
    """Each run's failed criteria, judged here from the JSON's bench figures."""
    c = data["criteria"]
    out = set()
    for r in data["runs"]:
        figures = {
            "settling_time_s": r["bench"]["settling_time_s"],
            "overshoot_pct": r["bench"]["overshoot_pct"],
            "steady_state_error": r["steady_state_error"]["bench"],
        }
        for name, value in figures.items():
            if value is None or not value < c[name]:
                out.add((r["name"], name))
    return out


def test_html_has_six_runs_inline_pngs_and_no_network(report):
    _, _, html, _, _ = report
    page = _page(html)
    rows = [r for r in page.rows if r]
    assert len(rows) == 6 * 4  # six runs, Table I's four figures each
    assert sorted({r[0][1] for r in rows}) == sorted(NAMES)
    assert len(page.imgs) == 6  # Figs. 4-9
    for src in page.imgs:
        head, _, payload = src.partition(",")
        assert head == "data:image/png;base64"
        assert base64.b64decode(payload, validate=True).startswith(PNG)
    text = html.read_text()
    assert not re.search(r"https?://", text)
    assert "<script" not in text and "<link" not in text
    # The links to the logs are relative, and lead to the logs.
    logs = [u for u in page.urls if not u.startswith("data:")]
    assert len(logs) == 6
    assert all((html.parent / u).is_file() and not Path(u).is_absolute() for u in logs)


def test_html_cells_coloured_by_the_criteria(report):
    _, data, html, _, _ = report
    rows = [r for r in _page(html).rows if r]
    c = data["criteria"]
    by_run = {r["name"]: r for r in data["runs"]}
    seen = 0
    for run, figure, _paper, _ref, (bench_class, _), *_ in rows:
        r = by_run[run[1]]
        if figure[1] == "settling time":
            expect = r["bench"]["settling_time_s"] < c["settling_time_s"]
        elif figure[1] == "overshoot":
            expect = r["bench"]["overshoot_pct"] < c["overshoot_pct"]
        elif figure[1] == "steady state":
            expect = abs(1.0 - r["bench"]["steady_state"]) < c["steady_state_error"]
        else:
            assert bench_class == ""  # rise time: no criterion
            continue
        assert bench_class == ("meets" if expect else "fails"), (run, figure)
        seen += 1
    assert seen == 18


def test_a_figure_that_does_not_exist_is_none_with_its_reason(report, tmp_path):
    run, data, _, _, _ = report
    why = "the response never reached 90 % of the step"
    data = json.loads(json.dumps(data))
    data["runs"][1]["bench"]["rise_time_s"] = None
    data["runs"][1]["undefined"] = {"bench": {"rise_time_s": why}}
    edited = run / "edited.json"  # beside the original, so its logs' relative paths hold
    edited.write_text(json.dumps(data))
    out = tmp_path / "edited.html"
    assert main(["report", str(edited), "--html", str(out)]) == 0
    rows = [r for r in _page(out).rows if r]
    (cell,) = [r[4] for r in rows if r[0][1] == NAMES[1] and r[1][1] == "rise time"]
    assert cell == ("none", f"none ({why})")
    # The open loop is not in Table I: its paper cells say so.
    open_loop = [r[2][1] for r in rows if r[0][1] == "Open loop" and r[1][1] != "steady state"]
    assert open_loop == ["none (not in Table I)"] * 3


def test_margin_tune_and_sweep_json_are_tables(report, tmp_path):
    run, _, _, _, _ = report
    margin = {
        "settings": {},
        "margins": [
            {"controller": "PID 12/15/3", "parameter": "period", "base": 0.001,
             "tolerance": 0.02, "passes": 0.00171862, "fails": 0.00173733,
             "failed": "overshoot_pct", "runs": 11},
        ],
    }  # fmt: skip
    tune = {"settings": {}, "tune": {"gains": {"kp": 11.5}}, "margins": []}
    sweep = {"settings": {}, "sweep": {}, "summary": {"runs": 4}}
    args = ["report", str(run), "--html", str(tmp_path / "m.html")]
    for name, data in (("margin", margin), ("tune", tune), ("sweep", sweep)):
        (tmp_path / f"{name}.json").write_text(json.dumps(data))
        args += [f"--{name}", str(tmp_path / f"{name}.json")]
    assert main(args) == 0
    text = (tmp_path / "m.html").read_text()
    assert "<td>gains.kp</td><td>11.5</td>" in text
    assert "<td>runs</td><td>4</td>" in text
    row = "".join(
        f"<td>{v}</td>"
        for v in ("PID 12/15/3", "period", "0.001", "0.02", "0.00171862", "0.00173733")
    )
    assert row + "<td>overshoot_pct</td><td>11</td>" in text


def _md_tables(text: str) -> list[list[list[str]]]:
    tables, current = [], None
    for line in text.splitlines():
        if line.startswith("|"):
            cells = re.split(r"(?<!\\)\|", line.strip())[1:-1]
            if current is None:
                current = []
                tables.append(current)
            current.append(cells)
        else:
            current = None
    return tables


def test_markdown_tables_parse_and_figures_are_pngs_beside_it(report):
    _, _, _, md, _ = report
    text = md.read_text()
    tables = _md_tables(text)
    assert tables
    for t in tables:
        assert len({len(r) for r in t}) == 1, t[0]
        assert set("".join(t[1])) <= set("-")  # the header rule
    table1 = next(t for t in tables if t[0][:2] == [" run ", " figure "])
    assert len(table1) == 2 + 6 * 4
    assert sorted({r[0].strip() for r in table1[2:]}) == sorted(NAMES)
    images = re.findall(r"!\[Fig\. (\d)\]\(([^)]+)\)", text)
    assert [n for n, _ in images] == ["4", "5", "6", "7", "8", "9"]
    for _, src in images:
        assert not Path(src).is_absolute()
        assert (md.parent / src).read_bytes().startswith(PNG)


def test_junit_structure_and_failures_match_the_criteria(report):
    _, data, _, _, xml = report
    root = ET.parse(xml).getroot()
    assert root.tag == "testsuites"
    (suite,) = root.findall("testsuite")
    cases = suite.findall("testcase")
    assert len(cases) == 6 * 3
    failures = [c for c in cases if c.find("failure") is not None]
    for el in (root, suite):
        assert int(el.get("tests")) == len(cases)
        assert int(el.get("failures")) == len(failures)
        assert int(el.get("errors")) == 0
    assert {(c.get("classname"), c.get("name")) for c in cases} == {
        (n, k) for n in NAMES for k in ("settling_time_s", "overshoot_pct", "steady_state_error")
    }
    assert {(c.get("classname"), c.get("name")) for c in failures} == _fails(data)
    # The message states the figure and the limit.
    c = data["criteria"]
    for case in failures:
        msg = case.find("failure").get("message")
        assert f"limit < {c[case.get('name')]:g}" in msg


def _chromium() -> str | None:
    found = shutil.which("chromium")
    if found is None and os.environ.get("CI") == "true":
        pytest.fail("chromium is not installed (CI installs it: .ci/run)")
    return found


def test_chromium_renders_the_page_and_every_image_loads(report, tmp_path):
    chromium = _chromium()
    if chromium is None:
        pytest.skip("chromium is not installed")
    _, _, html, _, _ = report
    flags = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*flags, f"--screenshot={shot}", "--window-size=1280,4000", html.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[:2] == (4000, 1280)
    assert not np.all(pixels == pixels[0, 0])  # not blank
    # Whether each image decoded: a copy of the page with a script (the page has none)
    # that marks every image by its decoded width, read back from the DOM.
    probe = tmp_path / "probe.html"
    probe.write_text(
        html.read_text().replace(
            "</body>",
            "<script>window.addEventListener('load', () => { for (const i of document.images)"
            " i.setAttribute('data-width', i.complete ? i.naturalWidth : 0); });</script></body>",
        )
    )
    dom = subprocess.run(
        [*flags, "--dump-dom", probe.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    widths = re.findall(r'data-width="(\d+)"', dom)
    assert len(widths) == 6
    assert all(int(w) > 0 for w in widths), widths
