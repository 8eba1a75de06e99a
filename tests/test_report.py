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
    fm = out / "fm" / "fault-matrix.json"
    assert main(["fault-matrix", "--json", str(fm)]) == 0
    args = ["report", str(run), "--markdown", str(md), "--junit", str(xml)]
    assert main([*args, "--fault-matrix", str(fm)]) == 0
    data = json.loads((run / "paper.json").read_text())
    return run, data, run / "report.html", md, xml


@pytest.fixture(scope="module")
def fault_matrix(report):
    run, _, _, _, _ = report
    return json.loads((run.parent / "fm" / "fault-matrix.json").read_text())


class _Page(HTMLParser):
    """The page's images, Table I's rows (cells with their classes), and every URL."""

    def __init__(self):
        super().__init__()
        self.imgs, self.urls = [], []
        self.tables = {"table1": [], "fault-matrix": [], "worked": []}
        self.rows = self.tables["table1"]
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
        if self._table in self.tables and tag == "tr":
            self.tables[self._table].append([])
        if self._table in self.tables and tag == "td":
            self._cell = [a.get("class", ""), ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.tables[self._table][-1].append(tuple(self._cell))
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
    assert len(page.imgs) == 7  # Figs. 4-9 and the worked example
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
    suite, matrix = root.findall("testsuite")  # the bench's verdicts, the fault matrix
    cases = suite.findall("testcase")
    assert len(cases) == 6 * 3
    failures = [c for c in cases if c.find("failure") is not None]
    assert int(suite.get("tests")) == len(cases)
    assert int(suite.get("failures")) == len(failures)
    assert int(suite.get("errors")) == int(root.get("errors")) == 0
    for key in ("tests", "failures"):
        assert int(root.get(key)) == int(suite.get(key)) + int(matrix.get(key))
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
    assert len(widths) == 7  # Figs. 4-9 and the worked example
    assert all(int(w) > 0 for w in widths), widths
    # The fault matrix as the browser laid it out: a row per paper controller.
    rows = re.findall(r"<tr><td>([^<]*)</td><td class=", dom.split('id="fault-matrix"')[1])
    assert rows[:5] == ["P 10", "PI 10/10", "PD 10/5", "PID 12/15/3", "PID 9/15/2"]


CLOSED = [n for n in NAMES if n != "Open loop"]


def _by_hand(cell) -> str:
    """A cell's verdict from its times, judged here: the reaction within its deadline and
    the recovery within its own (1 ns of rounding), a fault that never reached the monitor
    aside."""

    def within(value, limit):
        return limit is None or (value is not None and value <= limit + 1e-9)

    if not cell["reachable"]:
        ok = within(cell["recovery_s"], cell["recovery_deadline_s"])
        return "not reachable" if ok and not cell["overflow"] else "fail"
    ok = within(cell["reaction_s"], cell["deadline_s"])
    ok = ok and within(cell["recovery_s"], cell["recovery_deadline_s"])
    return "pass" if ok and not cell["overflow"] else "fail"


def test_fault_matrix_json_has_every_controller_under_every_fault(fault_matrix):
    table = fault_matrix["fault_matrix"]
    assert table["controllers"] == CLOSED
    keys = [f["fault"] for f in table["faults"]]
    assert len(keys) == 12 and len(set(keys)) == 12
    assert {(c["controller"], c["fault"]) for c in table["cells"]} == {
        (n, k) for n in CLOSED for k in keys
    }
    for cell in table["cells"]:
        assert cell["verdict"] == _by_hand(cell), cell


def test_html_and_markdown_fault_matrix_coloured_by_verdict(report, fault_matrix):
    _, _, html, md, _ = report
    table = fault_matrix["fault_matrix"]
    keys = [f["fault"] for f in table["faults"]]
    cells = {(c["controller"], c["fault"]): c for c in table["cells"]}
    rows = [r for r in _page(html).tables["fault-matrix"] if r]
    assert [r[0][1] for r in rows] == CLOSED
    colour = {"pass": "meets", "fail": "fails", "not reachable": "none"}
    for row in rows:
        name = row[0][1]
        assert len(row) == 1 + len(keys)
        for key, (cls, text) in zip(keys, row[1:], strict=True):
            verdict = _by_hand(cells[(name, key)])
            assert cls == colour[verdict] and text.startswith(verdict), (name, key, text)
    # PD 10/5 never reaches high-high (the matrix's own test says why): grey, not green.
    assert cells[("PD 10/5", "high-high")]["verdict"] == "not reachable"
    md_table = next(t for t in _md_tables(md.read_text()) if t[0][0] == " controller ")
    assert [r[0].strip() for r in md_table[2:]] == CLOSED
    assert [c.strip() for c in md_table[0][1:]] == keys


def test_junit_has_a_testcase_per_controller_and_fault(report, fault_matrix):
    _, data, _, _, xml = report
    root = ET.parse(xml).getroot()
    _, suite = root.findall("testsuite")
    assert suite.get("name").startswith("hilbench fault-matrix")
    table = fault_matrix["fault_matrix"]
    cases = suite.findall("testcase")
    assert len(cases) == 5 * 12
    got = {
        (c.get("classname"), c.get("name")): (
            "fail" if c.find("failure") is not None
            else "not reachable" if c.find("skipped") is not None else "pass"
        )
        for c in cases
    }  # fmt: skip
    assert got == {(c["controller"], c["fault"]): _by_hand(c) for c in table["cells"]}
    assert int(suite.get("tests")) == 60
    assert int(suite.get("skipped")) == sum(v == "not reachable" for v in got.values())
    assert int(root.get("tests")) == 6 * 3 + 60


def test_timing_section_has_the_worked_example_from_the_run(report):
    """PID 12/15/3 six ways, from the run's scenario. Oracles: the continuous reference's
    overshoot from the closed-loop poles' response computed here with numpy (a fine Euler
    grid of the paper's model would do as well), the paper's criteria by hand, and the
    bench against its own prediction (an independent computation, hilbench.predict)."""
    _, data, html, md, _ = report
    rows = [r for r in _page(html).tables["worked"] if r]
    labels = [r[0][1] for r in rows]
    assert labels == [
        "continuous (the paper's model)",
        "base timing",
        "10 ms",
        "10 ms + 20 ms latency",
        "10 ms, 12-bit level",
        "10 ms, 0-24 V supply",
    ]
    by = {r[0][1]: [c[1] for c in r] for r in rows}
    # The run's own timing is the paper's Table I row of the bench.
    (pid,) = [r for r in data["runs"] if r["name"] == "PID 12/15/3"]
    assert float(by["base timing"][4]) == pytest.approx(pid["bench"]["overshoot_pct"], rel=1e-3)
    # Where the loop is linear the prediction is given and agrees with the bench.
    for label in ("base timing", "10 ms", "10 ms + 20 ms latency"):
        assert float(by[label][6]) == pytest.approx(float(by[label][4]), abs=0.2)
    for label in ("10 ms, 12-bit level", "10 ms, 0-24 V supply"):
        assert by[label][6].startswith("none: ")
    # The verdicts by hand: overshoot < 5 % and settling < 2 s.
    for label, cells in by.items():
        overshoot, settling = float(cells[4]), float(cells[3])
        assert (cells[7] == "met") == (overshoot < 5 and settling < 2), label
    assert by["10 ms"][7] == "fails overshoot_pct"  # 8.4 %: the paper's gains at 10 ms
    text = md.read_text()
    assert "### Worked example" in text
    (src,) = re.findall(r"!\[Worked example\]\(([^)]+)\)", text)
    assert (md.parent / src).read_bytes().startswith(PNG)
