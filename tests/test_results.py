"""Table 1, its charts, the HTML report and `tandem reproduce`, on hand-made eval JSONs (no training)."""

import csv
import io
import json
import re
import shutil
import subprocess
import threading
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from tandem.cli import main
from tandem.config import ConfigError
from tandem.results import reproduce as rp
from tandem.results.plots import plot_bars
from tandem.results.report import build_report
from tandem.results.table import PAPER_TABLE1, load_eval_dir, load_eval_rows, paper_entry, write_table
from tandem.viz.gantt import plot_schedule

COMMAND = "tandem reproduce --reuse --episodes 4 <&>"  # <&> checks escaping in the page
COMMIT = "0123abc+dirty"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _eval_row(method: str, objects: int, sr: float, cp: float, ed: float) -> dict:
    """A `tandem eval --json` row with three seeds around the given means."""
    per_seed = [{"seed": s, "sr": sr + d, "cp": cp + d, "ed": ed + 10 * d} for s, d in enumerate((-0.01, 0.0, 0.01))]
    std = 0.008164965809277261  # of (-0.01, 0, 0.01)
    return {
        "method": method,
        "objects": objects,
        "episodes": 4,
        "seeds": 3,
        "sr": {"mean": sr, "std": std},
        "cp": {"mean": cp, "std": std},
        "ed": {"mean": ed, "std": 10 * std},
        "per_seed": per_seed,
    }


ROWS = [
    _eval_row("ours", 1, 0.86, 0.94, 4.8),
    _eval_row("ours", 2, 0.33, 0.75, 16.4),
    _eval_row("expert", 1, 0.81, 0.90, 5.2),
    _eval_row("sequential", 2, 0.35, 0.78, 16.3),
]


def _write_evals(results: Path, rows=ROWS) -> Path:
    d = results / "eval"
    d.mkdir(parents=True, exist_ok=True)
    for r in rows:
        (d / f"{r['method']}_{r['objects']}obj.json").write_text(json.dumps(r))
        (d / f"{r['method']}_{r['objects']}obj_records.jsonl").write_text("")
    return d


# --- table -----------------------------------------------------------------------------------


def test_paper_numbers_are_fractions_and_seconds():
    ours = paper_entry("ours", 1)
    assert ours == {
        "row": "Ours",
        "sr": {"mean": 0.513, "std": 0.02},
        "cp": {"mean": 0.652, "std": 0.038},
        "ed": {"mean": 6.4, "std": 0.2},
    }
    assert paper_entry("single-arm", 2)["cp"] == {"mean": 0.14, "std": 0.016}
    assert paper_entry("expert", 1) is None and paper_entry("expert-sequential", 2) is None
    for method in ("rl-scratch", "hrl", "sequential", "single-arm", "ours"):
        for k in (1, 2):
            e = paper_entry(method, k)
            assert 0 <= e["sr"]["mean"] <= 1 and 0 <= e["cp"]["mean"] <= 1
            assert e["ed"]["mean"] in (10.0, 20.0) or 5 < e["ed"]["mean"] < 20  # ED stays in seconds
    assert set(PAPER_TABLE1) == {"RL-Scratch", "Hierarchical RL", "Sequential Planning", "Ours (Single Arm)", "Ours"}


def test_table_files_from_eval_jsons(tmp_path):
    rows = load_eval_dir(_write_evals(tmp_path))
    assert [(r["method"], r["objects"]) for r in rows] == [("expert", 1), ("ours", 1), ("ours", 2), ("sequential", 2)]
    paths = write_table(rows, tmp_path, COMMAND, COMMIT)

    # JSON: the eval rows unchanged, plus "paper" (tandem's units) or null, and "layouts"
    # (these rows name none, as before the distributions were named: the default)
    data = json.loads(paths["json"].read_text())
    assert len(data) == 4
    ours1 = next(r for r in data if r["method"] == "ours" and r["objects"] == 1)
    assert {k: v for k, v in ours1.items() if k != "paper"} == {**ROWS[0], "layouts": "default"}
    assert [r["layouts"] for r in data] == ["default", "default", "mixed", "mixed"]
    assert ours1["paper"]["row"] == "Ours" and ours1["paper"]["sr"]["mean"] == 0.513
    assert next(r for r in data if r["method"] == "expert")["paper"] is None
    assert next(r for r in data if r["method"] == "sequential")["paper"]["ed"] == {"mean": 17.1, "std": 0.2}

    # Markdown: percent for SR and CP (tandem and paper alike), seconds for ED; command and commit named
    md = paths["md"].read_text()
    assert f"`{COMMAND}`" in md and f"`{COMMIT}`" in md
    assert md.count(COMMIT) >= 2  # header and footer
    assert "4 episodes x 3 seeds" in md
    table = [line for line in md.splitlines() if line.startswith("| ")]
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert header[:5] == ["method", "paper row", "1 obj SR (%)", "1 obj CP (%)", "1 obj ED (s)"]
    assert header[5:8] == ["1 obj paper SR (%)", "1 obj paper CP (%)", "1 obj paper ED (s)"]
    assert len(header) == 14
    cells = {c[0]: c for c in ([x.strip() for x in line.strip("|").split("|")] for line in table[2:])}
    assert list(cells) == ["expert", "ours", "sequential"]
    assert cells["ours"][1:8] == [
        "Ours",
        "86.0 ± 0.8",
        "94.0 ± 0.8",
        "4.8 ± 0.1",
        "51.3 ± 2.0",
        "65.2 ± 3.8",
        "6.4 ± 0.2",
    ]
    assert cells["ours"][8:] == ["33.0 ± 0.8", "75.0 ± 0.8", "16.4 ± 0.1", "38.7 ± 2.4", "56.1 ± 4.8", "14.3 ± 0.2"]
    assert cells["expert"][1] == "—" and cells["expert"][5:] == ["—"] * 9  # no paper row, no 2-object eval
    # sequential has only a 2-object eval, but the paper's 1-object numbers are still shown
    assert cells["sequential"][2:5] == ["—"] * 3 and cells["sequential"][5:8] == [
        "48.2 ± 3.0",
        "66.5 ± 3.7",
        "7.6 ± 0.2",
    ]

    # CSV: one line per eval row, fractions, the paper converted to fractions
    lines = list(csv.DictReader(io.StringIO(paths["csv"].read_text())))
    assert len(lines) == 4
    ours2 = next(r for r in lines if r["method"] == "ours" and r["objects"] == "2")
    assert float(ours2["sr_mean"]) == 0.33 and float(ours2["ed_mean"]) == 16.4
    assert float(ours2["paper_sr_mean"]) == 0.387 and float(ours2["paper_cp_std"]) == 0.048
    assert float(ours2["paper_ed_mean"]) == 14.3
    assert ours2["paper_row"] == "Ours" and ours2["command"] == COMMAND and ours2["git_commit"] == COMMIT
    assert next(r for r in lines if r["method"] == "expert")["paper_sr_mean"] == ""


def test_bad_eval_rows_are_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"method": "ours", "objects": 1, "sr": {"mean": 0.5}}))
    with pytest.raises(ValueError, match=r"bad\.json.*lacks.*sr\.std"):
        load_eval_rows([bad])
    bad.write_text(json.dumps({"method": "ours", "objects": 1, "sr": 1, "cp": 1, "ed": 1}))  # numbers, not stats
    with pytest.raises(ValueError, match=r"bad\.json.*lacks.*sr\.mean"):
        load_eval_rows([bad])
    bad.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"bad\.json: not a `tandem eval --json` row"):
        load_eval_rows([bad])
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(ROWS[0]))
    b.write_text(json.dumps(ROWS[0]))
    with pytest.raises(ValueError, match="both hold ours with 1 object"):
        load_eval_rows([a, b])


def test_each_two_object_layout_distribution_is_its_own_row_and_column_group(tmp_path):
    sides = {**_eval_row("ours", 2, 0.90, 0.95, 12.0), "layouts": "sides"}
    mixed = {**_eval_row("ours", 2, 0.33, 0.75, 16.4), "layouts": "mixed"}
    d = tmp_path / "eval"
    d.mkdir()
    for name, row in (("ours_1obj", ROWS[0]), ("ours_2obj", mixed), ("ours_2obj_sides", sides)):
        (d / f"{name}.json").write_text(json.dumps(row))
    rows = load_eval_dir(d)
    assert [(r["objects"], r["layouts"]) for r in rows] == [(1, "default"), (2, "mixed"), (2, "sides")]
    paths = write_table(rows, tmp_path, COMMAND, COMMIT)
    assert [r["layouts"] for r in json.loads(paths["json"].read_text())] == ["default", "mixed", "sides"]
    header = [c.strip() for c in paths["md"].read_text().splitlines()[6].strip("|").split("|")]
    assert header[8:14] == [f"2 obj {m}" for m in ("SR (%)", "CP (%)", "ED (s)")] + [
        f"2 obj sides {m}" for m in ("SR (%)", "CP (%)", "ED (s)")
    ]
    assert header[14:] == [f"2 obj paper {m}" for m in ("SR (%)", "CP (%)", "ED (s)")]
    ours = next(line for line in paths["md"].read_text().splitlines() if line.startswith("| ours "))
    cells = [c.strip() for c in ours.strip("|").split("|")]
    assert cells[8] == "33.0 ± 0.8" and cells[11] == "90.0 ± 0.8" and cells[14] == "38.7 ± 2.4"
    csv_rows = list(csv.DictReader(io.StringIO(paths["csv"].read_text())))
    assert [r["layouts"] for r in csv_rows] == ["default", "mixed", "sides"]
    html = build_report(tmp_path, COMMAND, COMMIT).read_text()
    # paper classes: 2 group headers, 6 metric headers, 6 cells of the one method
    assert "2 objects, sides layouts: tandem" in html and html.count('class="paper"') == 2 + 6 + 6
    out = plot_bars(rows, tmp_path / "bars.png", paper=True)
    assert out.read_bytes()[:8] == PNG_MAGIC
    # the same method, objects and layouts twice is refused; so is a distribution the count lacks
    (d / "again.json").write_text(json.dumps(sides))
    with pytest.raises(ValueError, match=r"both hold ours with 2 object\(s\) \(sides layouts\)"):
        load_eval_dir(d)
    (d / "again.json").write_text(json.dumps({**sides, "split": "validation"}))
    with pytest.raises(ValueError, match="split 'validation': Table 1 holds held-out evaluations only"):
        load_eval_dir(d)
    (d / "again.json").write_text(json.dumps({**ROWS[0], "layouts": "sides"}))
    with pytest.raises(ValueError, match=r"layouts 'sides' for 1 object\(s\), accepted \['default'\]"):
        load_eval_dir(d)


# --- plots -----------------------------------------------------------------------------------


def test_bar_charts_write_pngs(tmp_path):
    rows = load_eval_dir(_write_evals(tmp_path))
    for paper in (False, True):
        out = plot_bars(rows, tmp_path / "plots" / f"bars_{paper}.png", paper=paper)
        assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 10_000
    with pytest.raises(ValueError, match="no eval rows"):
        plot_bars([], tmp_path / "none.png")


# --- report ----------------------------------------------------------------------------------


class _Page(HTMLParser):
    """Collects img / video sources, table cells and elements' attributes."""

    def __init__(self):
        super().__init__()
        self.imgs, self.videos, self.rows, self.tables = [], [], [], []
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a)
        elif tag == "video":
            self.videos.append(a)
        elif tag == "table":
            self.tables.append(a.get("id"))
        elif tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append(self._cell)
            self._cell = None


def _segment(skill, obj, start, end):
    return {"skill": skill, "obj": obj, "start": start, "end": end, "outcome": "success"}


def _results_fixture(root: Path) -> Path:
    """A results/ tree as `tandem reproduce` leaves it, with tiny stand-ins; cwd must be ``root``."""
    results = root / "results"
    _write_evals(results)
    schedule = [[_segment("push", 0, 0.0, 1.5), _segment("bi_pick_place", 0, 1.5, 4.0)], [_segment("wait", 0, 0, 1.5)]]
    for m in ("ours", "sequential"):
        plot_schedule(schedule, results / "gantt" / f"{m}_2obj" / "seed0_layout0.png", m, time_limit=20.0)
    (results / "videos").mkdir()
    (results / "videos" / "ours_obj2_seed0.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42")
    plot_schedule(schedule, results / "videos" / "ours_obj2_seed0.png", "ours video")
    # an RL baseline's shipped training curve, collected into results/curves by the report
    curve = _mkdir(root / "checkpoints/baselines/hrl-1obj") / "training_curve.png"
    shutil.copy(results / "videos" / "ours_obj2_seed0.png", curve)
    main(["report", "--out", "results", "--command", COMMAND, "--commit", COMMIT])
    return results / "index.html"


def _mkdir(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


def test_report_has_the_table_and_images_that_exist(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    index = _results_fixture(tmp_path)
    results = index.parent
    for name in ("table1.md", "table1.csv", "table1.json", "plots/table1_bars.png", "plots/table1_vs_paper.png"):
        assert (results / name).is_file(), name
    assert (results / "curves" / "hrl_1obj.png").is_file()
    text = index.read_text()
    page = _Page()
    page.feed(text)
    assert "table1" in page.tables
    body: dict[str, list] = {}
    for r in page.rows:  # Table 1 comes first; later tables (physics faults) also start with the method
        if r and r[0] in ("expert", "ours", "sequential"):
            body.setdefault(r[0], r)
    assert body["ours"][2] == "86.0 ± 0.8" and "51.3 ± 2.0" in body["ours"]
    srcs = [a["src"] for a in page.imgs]
    assert {"plots/table1_bars.png", "plots/table1_vs_paper.png", "curves/hrl_1obj.png"} <= set(srcs)
    assert "gantt/ours_2obj/seed0_layout0.png" in srcs and "gantt/sequential_2obj/seed0_layout0.png" in srcs
    assert "videos/ours_obj2_seed0.png" in srcs
    for src in srcs:
        assert not src.startswith(("/", "http")) and (results / src).is_file(), src
    assert [v["src"] for v in page.videos] == ["videos/ours_obj2_seed0.mp4"] and "controls" in page.videos[0]
    # text is escaped: the command's <&> appears as entities, never as markup
    assert "&lt;&amp;&gt;" in text and "<&>" not in text
    assert "<script" not in text
    # rebuilding the page alone (no table files rewritten) gives the same table
    assert "86.0 ± 0.8" in build_report(results, COMMAND, COMMIT).read_text()


def test_a_report_with_a_corrupt_input_rewrites_nothing(tmp_path, monkeypatch):
    """Every input is read before a file is written: the failed rebuild leaves the last one whole."""
    monkeypatch.chdir(tmp_path)
    results = _results_fixture(tmp_path).parent
    before = {p: p.read_bytes() for p in results.rglob("*") if p.is_file()}
    _mkdir(results / "robustness")
    (results / "robustness" / "ours_1obj_mass.json").write_text("{corrupt")
    with pytest.raises(SystemExit):
        main(["report", "--out", "results", "--command", "another", "--commit", "c0ffee"])
    assert {p: p.read_bytes() for p in before} == before


def test_report_without_eval_results_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no eval results in .*eval"):
        main(["report", "--out", str(tmp_path / "results")])


CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)

# Marks each <img> with whether it decoded, and the table with its rendered height, once loaded.
PROBE = """<script>
window.addEventListener("load", () => {
  for (const img of document.images) img.dataset.loaded = String(img.complete && img.naturalWidth > 0);
  const t = document.getElementById("table1");
  document.body.dataset.tableHeight = t ? String(t.getBoundingClientRect().height) : "0";
});
</script>"""


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)")
def test_report_renders_in_headless_chromium(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    index = _results_fixture(tmp_path)
    probe = index.with_name("index_probe.html")  # a test copy: the report itself has no script
    probe.write_text(index.read_text().replace("</body>", PROBE + "</body>"))
    out = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            f"--user-data-dir={tmp_path / 'chromium-profile'}",
            "--virtual-time-budget=10000",
            "--dump-dom",
            probe.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    dom = _Page()
    dom.feed(out.stdout)
    assert "table1" in dom.tables
    assert any(r and r[0] == "ours" and "51.3 ± 2.0" in r for r in dom.rows)
    assert float(re.search(r'data-table-height="([\d.]+)"', out.stdout).group(1)) > 50
    assert len(dom.imgs) >= 6
    not_loaded = [a["src"] for a in dom.imgs if a.get("data-loaded") != "true"]
    assert not not_loaded, f"images that did not load in Chromium: {not_loaded}"


# --- reproduce -------------------------------------------------------------------------------


def _fake_checkpoints(root: Path, schedulers=()) -> None:
    for s in rp.SKILLS:
        _mkdir(root / "checkpoints/skills" / s).joinpath("policy.safetensors").write_bytes(b"")
    for m in schedulers:
        _mkdir(root / "checkpoints/scheduler" / m).joinpath("model.safetensors").write_bytes(b"")


class _FakeRunner:
    """Records each ``tandem`` argv and writes the files a real run would leave (empty)."""

    def __init__(self):
        self.calls: list[tuple[str, ...]] = []
        self.cwds: list[Path] = []

    def __call__(self, argv, log, cwd=Path(".")):
        self.calls.append(tuple(argv))
        self.cwds.append(Path(cwd))

        def at(flag):
            return Path(cwd) / argv[argv.index(flag) + 1]

        for flag in ("--json", "--records"):
            if flag in argv:
                _mkdir(at(flag).parent)
                at(flag).write_text("{}")
        if "--video" in argv:
            stem = f"{argv[argv.index('--method') + 1]}_obj{argv[argv.index('--objects') + 1]}_seed0"
            _mkdir(at("--video")).joinpath(stem + ".mp4").write_bytes(b"")
        if argv[0] == "plot-schedule":
            _mkdir(at("--out")).joinpath("seed0_layout0.png").write_bytes(b"")
        if argv[0] == "robustness":
            _mkdir(at("--out")).joinpath("robustness.md").write_text("")
        for flag in ("--run-dir", "--out"):
            if argv[0] in ("train-skill", "ship-skill") and flag in argv:
                _mkdir(at(flag)).joinpath("policy.safetensors").write_bytes(b"")
        return 0

    def commands(self, sub=None):
        return [c for c in self.calls if sub is None or c[0] == sub]


def _args(tmp_path, **kw):
    base = {"out": str(tmp_path / "results"), "state_dir": str(tmp_path / "state"), "episodes": 4, "seeds": 2}
    return rp.ReproduceArgs(**{**base, **kw})


def test_dry_run_lists_the_pipeline(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = _args(tmp_path, methods=("ours", "sequential", "hrl"), dry_run=True)
    r = rp.reproduce(args, command="tandem reproduce", commit="abc", progress=False)
    text = capsys.readouterr().out
    assert r["dry_run"]
    stages = re.findall(r"^\[\d+/\d+\] ([\w-]+):", text, flags=re.M)
    assert stages[:6] == ["skills", "ship", "starts", "demos", "schedulers", "baselines"]
    assert stages[6:] == ["ship-baselines", "eval", "videos", "gantt", "robustness", "report"]
    out = str(tmp_path / "results")
    for cmd in (
        "tandem train-skill push --resume --ppo.total-steps 7500000 --ppo.min-steps 6000000",
        "tandem train-skill bi_pick_place --resume --ppo.total-steps 6000000",
        "tandem collect-starts --skills checkpoints/skills --out runs/skills/bi_pick_place/start_bank.npz --resume",
        "tandem ship-skill bi_rotate",
        "tandem gen-demos --objects 2 --n 1000 --mode parallel --out runs/demos/parallel_2obj.hdf5",
        "tandem gen-demos --objects 1 --n 1000 --mode sequential --out runs/demos/sequential_1obj.hdf5",
        "tandem train-scheduler --data runs/demos/parallel_1obj.hdf5 runs/demos/parallel_2obj.hdf5 "
        "--out checkpoints/scheduler/ours --resume",
        "tandem train-baseline hrl --objects 2 --resume",
        "tandem ship-baseline hrl --objects 2",
        f"tandem eval --method ours --objects 2 --episodes 4 --seeds 2 --json {out}/eval/ours_2obj.json "
        f"--records {out}/eval/ours_2obj_records.jsonl",
        f"tandem eval --method ours --objects 2 --episodes 4 --seeds 2 --layouts sides "
        f"--json {out}/eval/ours_2obj_sides.json --records {out}/eval/ours_2obj_sides_records.jsonl",
        f"tandem eval --method sequential --objects 1 --episodes 1 --seeds 1 --num-envs 1 --video {out}/videos",
        f"tandem plot-schedule {out}/eval/sequential_2obj_records.jsonl --out {out}/gantt/sequential_2obj",
        f"tandem robustness --out {out} --episodes 4 --seeds 2 --methods ours sequential",
        f"tandem report --out {out} --command 'tandem reproduce' --commit abc",
    ):
        assert cmd in text, cmd
    # methods left out are neither trained nor evaluated
    assert "single-arm" not in text and "rl-scratch" not in text and "--method expert" not in text
    assert not (tmp_path / "state").exists() and not (tmp_path / "results").exists()  # nothing written


def test_reuse_runs_evaluation_only_and_skips_finished_stages(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _fake_checkpoints(tmp_path, schedulers=("ours",))
    runner = _FakeRunner()
    r = rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours")), "tandem reproduce", "abc", runner, False)
    assert r["ok"], r["problems"]
    # per method: 1 object, 2 objects mixed, 2 objects sides; then the videos
    assert [c[0] for c in runner.calls] == ["eval"] * 6 + ["eval"] * 2 + ["plot-schedule"] * 2 + [
        "robustness",
        "report",
    ]
    assert [s["name"] for s in r["stages"]] == ["eval", "videos", "gantt", "robustness", "report"]
    assert all(s["status"] == "done" for s in r["stages"])
    saved = json.loads((tmp_path / "results/reproduce.json").read_text())
    assert saved["command"] == "tandem reproduce" and saved["git_commit"] == "abc" and "wall_s" in saved["stages"][0]
    for stage in ("eval", "videos", "gantt", "robustness"):
        assert (tmp_path / "state" / f"{stage}.done").is_file()
    assert not (tmp_path / "state" / "report.done").exists()  # the report always reruns

    # Rerun: every finished stage is skipped; only the report runs again.
    again = _FakeRunner()
    r2 = rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours")), "tandem reproduce", "abc", again, False)
    assert r2["ok"] and [c[0] for c in again.calls] == ["report"]
    assert [s["status"] for s in r2["stages"]] == ["done earlier"] * 4 + ["done"]
    assert r2["stages"][0]["wall_s"] == r["stages"][0]["wall_s"]  # the wall time of the run that did it

    # The dry run shows them done; a lost output reruns its command and the stages after it.
    rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours"), dry_run=True), "tandem reproduce", "abc")
    text = capsys.readouterr().out
    assert "(done)" in text and "  done  tandem eval --method expert --objects 1" in text
    (tmp_path / "results/eval/expert_2obj.json").unlink()
    third = _FakeRunner()
    rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours")), "tandem reproduce", "abc", third, False)
    evals = [c for c in third.commands("eval") if "--records" in c]
    assert len(evals) == 1 and evals[0][2:5] == ("expert", "--objects", "2")
    assert len(third.commands("plot-schedule")) == 2  # downstream of a rerun reruns
    assert len(third.commands("robustness")) == 1

    # Changed flags make different commands: the evaluation reruns.
    fourth = _FakeRunner()
    rp.reproduce(_args(tmp_path, reuse=True, methods=("expert",), episodes=5), "tandem reproduce", "abc", fourth, False)
    assert len(fourth.commands("eval")) == 3 and all("5" in c for c in fourth.commands("eval"))


def test_missing_checkpoint_in_reuse_is_reported_and_skipped(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _fake_checkpoints(tmp_path)  # skills, but no scheduler checkpoint for ours
    runner = _FakeRunner()
    r = rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours")), "tandem reproduce", "abc", runner, False)
    assert not r["ok"]
    assert "will skip `tandem eval --method ours" in capsys.readouterr().err
    missing = "checkpoints/scheduler/ours/model.safetensors"
    assert any(missing in p and "--method ours --objects 1" in p for p in r["problems"])
    # the other method is still evaluated, and the report still built
    assert [c[2] for c in runner.commands("eval")] == ["expert"] * 3 and runner.commands("report")
    assert not (tmp_path / "state" / "eval.done").exists()  # incomplete: rerun after shipping ours
    assert (tmp_path / "state" / "steps").is_dir()

    # Through the CLI: a clear message naming the path and a non-zero exit, not a traceback.
    monkeypatch.setattr(rp, "run_subprocess", _FakeRunner())
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--reuse", "--methods", "ours", "--out", "results", "--state-dir", "state2"])
    assert missing in str(e.value.code) and "finished with problems" in str(e.value.code)


def test_reproduce_evaluates_the_two_object_layouts_asked_for(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _fake_checkpoints(tmp_path)
    runner = _FakeRunner()
    rp.reproduce(_args(tmp_path, reuse=True, methods=("expert",), layouts=("sides",)), "r", "abc", runner, False)
    evals = [c for c in runner.commands("eval") if "--records" in c]
    assert [(c[4], c[c.index("--layouts") + 1] if "--layouts" in c else None) for c in evals] == [
        ("1", None),
        ("2", "sides"),
    ]
    with pytest.raises(ConfigError, match="--layouts \\['default'\\]: accepted a non-empty subset of"):
        rp.ReproduceArgs(layouts=("default",))


def test_reuse_without_robustness_leaves_its_stage_out(tmp_path):
    stages = rp.build_stages(_args(tmp_path, reuse=True, robustness=False), "tandem reproduce", "abc")
    assert "robustness" not in [s.name for s in stages]
    # Methods outside ours, sequential and the expert have no robustness stage either.
    stages = rp.build_stages(_args(tmp_path, reuse=True, methods=("hrl",)), "tandem reproduce", "abc")
    assert "robustness" not in [s.name for s in stages]


def test_reproduce_refuses_unknown_methods():
    with pytest.raises(ConfigError, match="accepted a non-empty subset of"):
        rp.ReproduceArgs(methods=("ours", "bogus"))


def test_the_slot_task_summary_and_its_page_section(tmp_path):
    """tandem slot-summary turns eval JSONs and records into the slot table (ratios and
    same-slot pushes included), and the report shows it."""
    folder = tmp_path / "issue15"
    folder.mkdir()

    def write(method, ed, schedule, success=True, sr=1.0):
        stat = lambda v, std=0.0: {"mean": v, "std": std}  # noqa: E731
        (folder / f"{method}_2obj_sides.json").write_text(
            json.dumps({"sr": stat(sr), "cp": stat(1.0), "ed": stat(ed), "two_at_once": stat(0.2, 0.1)})
        )
        rec = {"seed": 0, "layout": 0, "success": success, "ed": ed, "schedule": schedule}
        (folder / f"{method}_2obj_sides_records.jsonl").write_text(json.dumps(rec) + "\n")

    def push(x, t0, t1, obj, outcome="success"):
        return {"skill": "push", "obj": obj, "omega": [x, 0.0], "start": t0, "end": t1, "outcome": outcome}

    moved = dict(push(0.14, 0, 2, 0), others_moved=0.03)  # moved the other box 3 cm
    still = dict(push(0.15, 1, 3, 1), others_moved=0.0)
    write("ours", 9.0, [[moved], [still]])  # two at once, one slot
    write("sequential", 12.0, [[push(0.14, 0, 2, 0)], [push(0.51, 2, 4, 1)]], sr=0.9)  # one after the other
    turn = {
        "skill": "rotate",
        "obj": 0,
        "omega": [0.0],
        "start": 2.0,
        "end": 3.0,
        "others_moved": 0.0,
        "outcome": "success",
    }
    write("expert", 10.5, [[push(0.14, 0, 2, 0), turn], [push(0.51, 0, 2, 1, "timeout")]], success=False)
    main(["slot-summary", str(folder)])
    out = json.loads((folder / "summary.json").read_text())["2obj_sides"]
    assert out["methods"]["ours"]["push_pairs"] == 1 and out["methods"]["ours"]["same_slot"] == 1
    assert out["methods"]["sequential"]["push_pairs"] == 0
    assert out["ratios"]["ours/sequential"]["ed_ratio"] == pytest.approx(0.75)
    assert out["ratios"]["ours/sequential"]["ed_ratio_both_solved"] == pytest.approx(0.75)
    assert out["ratios"]["ours/sequential"]["ed_ratio_95"] == pytest.approx([0.75, 0.75])  # one layout
    assert out["ratios"]["expert/sequential"]["ed_ratio"] == pytest.approx(10.5 / 12.0)  # the expert, imitated
    assert "expert/expert-sequential" not in out["ratios"]  # no expert-sequential records
    # ours: both push during 1-2 s, one during 0-1 and 2-3, nothing for 6 s; sequential: one at a time
    assert out["methods"]["ours"]["time_budget_s"] == pytest.approx(
        {"two one-arm skills": 1.0, "one-arm skill, other arm idle": 2.0, "bimanual skill": 0.0}
        | {"both arms idle": 6.0, "pairable": 2.0}
    )
    seq = out["methods"]["sequential"]["time_budget_s"]
    assert seq["one-arm skill, other arm idle"] == 4.0 and seq["both arms idle"] == 8.0 and seq["pairable"] == 2.0
    md = (folder / "summary.md").read_text()
    assert "| 2 objects, sides | sequential | 12.00 | 0.00 | 4.00 | 0.00 | 8.00 | 2.00 | 0.833 |" in md
    assert "| 2 objects, sides | ours | 100.0 ± 0.0 | 100.0 ± 0.0 | 9.00 ± 0.00 | 20.0 ± 10.0 | 1 of 1 |" in md
    assert "| 2 objects, sides | ours/sequential | 0.750 | 0.750-0.750 | +10.0 | 1 | 0.750 |" in md
    assert "| 2 objects, sides | expert/sequential | 0.875 | 0.875-0.875 | +10.0 | 0 | - |" in md  # none both solved
    assert "| 2 objects, sides | ours | 9.00 | 1.00 | 2.00 | 0.00 | 6.00 | 2.00 | - |" in md
    assert "| task | method | push | rotate | all |" in md  # idle boxes moved, per skill
    assert "| 2 objects, sides | ours | 50.0 % (2) | - | 50.0 % (2) |" in md
    assert "| 2 objects, sides | expert | - | 0.0 % (1) | 0.0 % (1) |" in md
    # how the skill runs ended: timed out / lost / runs; two pushes at once are two runs
    assert "| 2 objects, sides | expert | 1 / 0 / 2 | 0 / 0 / 1 |" in md
    assert "| 2 objects, sides | ours | 0 / 0 / 2 | - |" in md
    assert out["methods"]["expert"]["skill_outcomes"] == {
        "push": {"success": 1, "timeout": 1},
        "rotate": {"success": 1},
    }
    html = build_report(tmp_path, COMMAND, COMMIT).read_text()
    assert "Staging slots" in html and "1 of 1" in html and "0.750" in html
    assert "Where the time goes" in html and "0.833" in html
    assert "How the skill runs ended" in html and "1 / 0 / 2" in html
    assert "idle box moved &gt; 2 cm (runs)" in html or "idle box moved > 2 cm (runs)" in html
    assert 'href="issue15/reproduce.json"' not in html  # no record, no link
    assert "approach library" not in html
    (folder / "reproduce.json").write_text("{}")
    shutil.copytree(folder, folder / "approach")  # the approach library's results, a section of their own
    html = build_report(tmp_path, COMMAND, COMMIT).read_text()
    assert 'href="issue15/reproduce.json"' in html
    assert "Staging slots with the approach library" in html and 'href="issue15/approach/summary.md"' in html
    assert 'id="issue15_approach_ratios"' in html


def test_idle_box_moves_count_each_run_once_and_skip_runs_without_an_idle_box():
    from tandem.results.slots import idle_box_moves

    def seg(skill, moved):
        return {"skill": skill, "obj": 0, "omega": [], "start": 0.0, "end": 1.0, "others_moved": moved}

    bi = [seg("bi_rotate", 0.03)]
    rec = {"schedule": [[seg("push", 0.01), *bi, seg("wait", None)], [seg("push", None), *bi]]}
    old = {"schedule": [[{"skill": "push", "obj": 0, "omega": [], "start": 0.0, "end": 1.0}], []]}
    out = idle_box_moves([rec, old])
    assert out["push"] == {"runs": 1, "displaced_share": 0.0}  # None: the other arm had the box
    assert out["bi_rotate"] == {"runs": 1, "displaced_share": 1.0}  # both lanes, one run
    assert out["all"] == {"runs": 2, "displaced_share": 0.5} and "wait" not in out
    assert idle_box_moves([old]) == {}


def test_the_ed_ratio_interval_resamples_layouts_in_pairs():
    """A parallel schedule 0.9 as long as the sequential one on every layout has the interval
    0.9-0.9 (pairs resampled together); independent EDs give an interval around the ratio."""
    from tandem.results.slots import ratio_interval

    rng = np.random.default_rng(1)
    seq = [{"seed": 0, "layout": i, "ed": float(e)} for i, e in enumerate(rng.uniform(10, 14, 300))]
    par = [dict(r, ed=0.9 * r["ed"]) for r in seq]
    assert ratio_interval(par, seq) == pytest.approx((0.9, 0.9))
    par = [dict(r, ed=float(e)) for r, e in zip(seq, rng.uniform(9, 13, 300), strict=True)]
    lo, hi = ratio_interval(par, seq)
    ratio = np.mean([r["ed"] for r in par]) / np.mean([r["ed"] for r in seq])
    assert lo < ratio < hi and hi - lo > 0.01
    assert np.isnan(ratio_interval(par[:5], seq[5:])).all()  # no layout in common


def test_the_both_solved_ratio_counts_only_layouts_both_methods_solved():
    """Layout 0 solved by both (ED 9 against 10), layout 1 by the parallel method only, layout 2
    by neither, layout 3 missing from the sequential records: one layout, ratio 0.9."""
    from tandem.results.slots import both_solved_ratio

    def rec(layout, ed, success):
        return {"seed": 0, "layout": layout, "ed": ed, "success": success}

    par = [rec(0, 9.0, True), rec(1, 5.0, True), rec(2, 20.0, False), rec(3, 4.0, True)]
    seq = [rec(0, 10.0, True), rec(1, 20.0, False), rec(2, 20.0, False)]
    n, ratio = both_solved_ratio(par, seq)
    assert n == 1 and ratio == pytest.approx(0.9)
    assert both_solved_ratio(par[1:], seq) == (0, None)


def test_pairable_time_pairs_each_arm_with_the_other_object_only():
    """Left on box 0 for 2 s and box 1 for 1 s, right on box 1 for 2 s and box 0 for 1.5 s:
    left-on-0 can overlap right-on-1 (2 s) and left-on-1 right-on-0 (1 s); same-box time pairs
    with nothing, and time after ED does not count."""
    from tandem.results.slots import pairable

    def seg(skill, obj, t0, t1):
        return {"skill": skill, "obj": obj, "start": t0, "end": t1}

    left = [seg("push", 0, 0, 2), seg("wait", 0, 2, 3), seg("rotate", 1, 3, 4)]
    right = [seg("push", 1, 0, 2), seg("bi_rotate", 0, 2, 3), seg("push", 0, 4, 5.5)]
    assert pairable({"ed": 6.0, "schedule": [left, right]}) == pytest.approx(3.0)
    assert pairable({"ed": 5.0, "schedule": [left, right]}) == pytest.approx(3.0)  # right on 0: 1 s
    assert pairable({"ed": 4.5, "schedule": [left, right]}) == pytest.approx(2.5)  # right on 0: 0.5 s
    assert pairable({"ed": 6.0, "schedule": [left, [seg("push", 0, 0, 5)]]}) == pytest.approx(1.0)


def test_the_time_budget_counts_two_at_once_as_the_eval_does():
    """The budget's two-one-arm-skills span over ED is the eval JSON's two_at_once."""
    from tandem.skills import registry
    from tandem.task.metrics import time_budget, two_at_once

    lanes = [
        [("push", 0.0, 2.0), ("bi_push", 2.5, 3.5), ("rotate", 4.0, 6.5)],
        [("rotate", 1.0, 2.2), ("bi_push", 2.5, 3.5), ("wait", 3.5, 4.5), ("push", 4.5, 9.0)],
    ]
    b = time_budget(lanes, 8.0, registry.bimanual())
    assert b["two one-arm skills"] / 8.0 == pytest.approx(two_at_once(lanes, 8.0, registry.one_arm()))
    assert sum(b.values()) == pytest.approx(8.0)


def test_the_time_budget_counts_an_approach_beside_a_push_as_idle():
    """approach only readies a pad: beside a push it is no second skill at once."""
    from tandem.skills import registry
    from tandem.task.metrics import time_budget

    lanes = [[("push", 0.0, 2.0), ("bi_rotate", 2.0, 2.5)], [("approach", 0.0, 2.0), ("bi_rotate", 2.0, 2.5)]]
    b = time_budget(lanes, 3.0, registry.bimanual(), registry.scripted())
    assert registry.scripted() == {"wait", "approach"}
    assert b["two one-arm skills"] == 0.0
    assert b["one-arm skill, other arm idle"] == pytest.approx(2.0)
    assert b["bimanual skill"] == pytest.approx(0.5)
    assert sum(b.values()) == pytest.approx(3.0)


def _push(obj, t0, t1, x, y=0.0):
    return {"skill": "push", "obj": obj, "omega": [x, y], "start": t0, "end": t1}


def test_same_slot_pushes_count_overlapping_pairs_over_records_by_the_nearest_slot():
    """Slots at x = 0.14 and 0.51 (y = 0). Record 1: two pushes at once to the far slot (one
    slot) and, later, a rotate beside a push (no pair); record 2: a push to each slot at once,
    then two pushes that only touch in time (one ends as the other starts: not at once)."""
    from tandem.results.slots import same_slot_pushes

    rotate = {"skill": "rotate", "obj": 0, "omega": [0.3], "start": 3.0, "end": 4.0}
    one = {"schedule": [[_push(0, 0, 2, 0.50, 0.02), rotate], [_push(1, 1, 3, 0.52, -0.02), _push(1, 3, 5, 0.3)]]}
    two = {"schedule": [[_push(0, 0, 2, 0.14), _push(0, 6, 8, 0.5)], [_push(1, 0, 2, 0.51), _push(1, 4, 6, 0.5)]]}
    assert same_slot_pushes([one]) == (1, 1)
    assert same_slot_pushes([two]) == (1, 0)
    assert same_slot_pushes([one, two]) == (2, 1)


def test_pairable_time_sums_an_arms_runs_on_one_object_and_is_capped_by_either_arms_total():
    """Two 1 s pushes of box 0 on the left beside 3 s on box 1 on the right pair for 2 s. With
    more than two boxes the pairs' sum can exceed an arm's own one-arm time, which caps it."""
    from tandem.results.slots import pairable

    def rec(left, right):
        return {"ed": 10.0, "schedule": [left, right]}

    assert pairable(rec([_push(0, 0, 1, 0.14), _push(0, 2, 3, 0.14)], [_push(1, 0, 3, 0.51)])) == pytest.approx(2.0)
    # left 2 s on box 0 against right 2 s on each of boxes 1 and 2: 4 s of pairs, left has 2 s
    assert pairable(rec([_push(0, 0, 2, 0.14)], [_push(1, 0, 2, 0.51), _push(2, 2, 4, 0.51)])) == pytest.approx(2.0)
    assert pairable(rec([_push(1, 0, 2, 0.51), _push(2, 2, 4, 0.51)], [_push(0, 0, 2, 0.14)])) == pytest.approx(2.0)


def test_idle_box_moves_read_every_run_of_a_lane_and_count_2_cm_as_not_displaced():
    """A run with no idle box (None) does not end the lane's count, and a box moved exactly
    ``DISPLACED`` is not displaced (more than 2 cm is)."""
    from tandem.results.slots import DISPLACED, idle_box_moves

    def seg(moved):
        return {"skill": "push", "obj": 0, "omega": [], "start": 0.0, "end": 1.0, "others_moved": moved}

    out = idle_box_moves([{"schedule": [[seg(None), seg(DISPLACED), seg(0.03)], []]}])
    assert out["push"] == {"runs": 2, "displaced_share": 0.5}


def test_the_time_budget_is_the_mean_over_episodes_and_only_sequential_rows_get_a_bound():
    """Two episodes: 4 s of two pushes at once with nothing else, and a 2 s push beside an
    approach (the other arm only readies its pad: idle), a 1 s bimanual turn, 7 s idle. The
    budget is their mean; the pairing bound 1 - pairable / ED is for sequential methods."""
    from tandem.results.slots import budget, budget_cells

    turn = {"skill": "bi_rotate", "obj": 0, "omega": [0.0], "start": 2.0, "end": 3.0}
    ready = {"skill": "approach", "obj": 0, "omega": [0.0], "start": 0.0, "end": 2.0}
    lone = {"ed": 10.0, "schedule": [[_push(0, 0, 2, 0.14), turn], [ready, turn]]}
    pair = {"ed": 4.0, "schedule": [[_push(0, 0, 4, 0.14)], [_push(1, 0, 4, 0.51)]]}
    b = budget([pair, lone])
    assert b["two one-arm skills"] == pytest.approx(2.0) and b["one-arm skill, other arm idle"] == pytest.approx(1.0)
    assert b["bimanual skill"] == pytest.approx(0.5) and b["both arms idle"] == pytest.approx(3.5)
    assert b["pairable"] == pytest.approx(2.0)
    row = {"time_budget_s": b, "ed": {"mean": 7.0}}
    assert budget_cells("t", "sequential", row)[-1] == f"{1 - 2.0 / 7.0:.3f}"
    assert budget_cells("t", "ours", row)[-1] == "-" and budget_cells("t", "expert", row)[-1] == "-"


def test_the_interval_cell_prints_three_decimals_or_a_dash_without_an_interval():
    from tandem.results.slots import interval_cell

    assert interval_cell({"ed_ratio_95": [0.81234, 0.9]}) == "0.812-0.900"
    assert interval_cell({"ed_ratio": 0.9}) == "-"


def test_the_ratio_interval_is_the_central_share_of_its_paired_resamples():
    """The interval holds ``level`` of the BOOTSTRAP paired resamples' ratios (those drawn
    with the fixed seed 0), for 95 % and for 50 %."""
    from tandem.results.slots import BOOTSTRAP, ratio_interval

    rng = np.random.default_rng(2)
    seq = [{"seed": 0, "layout": i, "ed": float(e)} for i, e in enumerate(rng.uniform(10, 14, 200))]
    par = [dict(r, ed=float(e)) for r, e in zip(seq, rng.uniform(8, 14, 200), strict=True)]
    pairs = np.array([(p["ed"], s["ed"]) for p, s in zip(par, seq, strict=True)])
    pick = np.random.default_rng(0).integers(0, len(pairs), (BOOTSTRAP, len(pairs)))
    ratios = pairs[pick, 0].mean(1) / pairs[pick, 1].mean(1)
    for level in (0.95, 0.5):
        lo, hi = ratio_interval(par, seq, level)
        assert np.mean((ratios >= lo) & (ratios <= hi)) == pytest.approx(level, abs=0.002)


@pytest.mark.parametrize(
    "content, match",
    [("{not json", "is not JSON"), (json.dumps({"sr": {"mean": 1.0}}), r"no \['cp', 'ed', 'two_at_once'\]")],
)
def test_the_slot_summary_names_an_eval_json_it_cannot_read(tmp_path, content, match):
    from tandem.results.slots import summarise

    with pytest.raises(FileNotFoundError, match="'.*nowhere' is not a folder of eval JSONs"):
        summarise(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="holds no <method>_<task>.json"):
        summarise(tmp_path)
    (tmp_path / "ours_1obj.json").write_text(content)
    with pytest.raises(ConfigError, match=match) as e:
        summarise(tmp_path)
    assert "ours_1obj.json" in str(e.value)


class _LoggingRunner(_FakeRunner):
    """A fake runner that writes to the log it is given and fails the commands named in ``fail``."""

    def __init__(self, fail=()):
        super().__init__()
        self.fail = fail
        self.lock = threading.Lock()
        self.running = self.most_at_once = 0

    def __call__(self, argv, log, cwd=Path(".")):
        with self.lock:
            self.running += 1
            self.most_at_once = max(self.most_at_once, self.running)
        with Path(log).open("a") as f:
            f.write(f"$ tandem {' '.join(argv)}\n")
        time.sleep(0.05)
        with self.lock:
            rc = super().__call__(argv, log, cwd)
            self.running -= 1
        return (3 if any(s in argv for s in self.fail) else rc), 1.5


def test_jobs_run_an_evaluation_stages_commands_at_once_with_one_log(tmp_path, monkeypatch):
    """--jobs 2: every command of the evaluation stages runs once, the robustness command gets
    --jobs, each command's output lands in its stage's log (no per-command log left), a
    failed command is a problem while the rest still run, and the runner's CPU seconds are
    recorded."""
    monkeypatch.chdir(tmp_path)
    _fake_checkpoints(tmp_path, schedulers=("ours",))
    runner = _LoggingRunner(fail=("sides",))
    args = _args(tmp_path, reuse=True, methods=("expert", "ours"), jobs=2)
    r = rp.reproduce(args, "tandem reproduce", "abc", runner, False)
    serial = _FakeRunner()
    serial_args = _args(tmp_path / "b", reuse=True, methods=("expert", "ours"))
    rp.reproduce(serial_args, "tandem reproduce", "abc", serial, False)
    assert sorted(c for c in runner.calls if c[0] != "robustness") == sorted(
        c for c in (tuple(s.replace("/b/", "/") for s in c) for c in serial.calls) if c[0] != "robustness"
    )
    (robust,) = runner.commands("robustness")
    assert robust[-2:] == ("--jobs", "2")
    sides = [c for c in runner.commands("eval") if "sides" in c]
    assert len(sides) == 2 and not r["ok"] and len(r["problems"]) == 2
    assert all("failed (exit 3)" in p and "sides" in p for p in r["problems"])
    evals = r["stages"][0]
    assert evals["status"] == "incomplete" and sum(s["status"] == "ran" for s in evals["steps"]) == 4
    assert all(s["cpu_s"] == 1.5 for s in evals["steps"]) and r["jobs"] == 2
    assert runner.most_at_once == 2
    assert evals["wall_s"] < 0.8 * sum(s["wall_s"] for s in evals["steps"])  # the stage's own clock
    log = (tmp_path / "state" / "eval.log").read_text()
    assert all(f"$ tandem {' '.join(c)}" in log for c in runner.commands("eval") if "--records" in c)
    assert sorted(p.name for p in (tmp_path / "state").glob("*.log")) == sorted(
        f"{s}.log" for s in ("eval", "videos", "gantt", "robustness", "report")
    )
    with pytest.raises(ConfigError, match="--jobs 0: accepted an integer >= 1"):
        rp.ReproduceArgs(jobs=0)


def test_run_subprocess_returns_the_exit_status_and_cpu_seconds(tmp_path):
    log = tmp_path / "x.log"
    rc, cpu = rp.run_subprocess(("eval", "--help"), log, tmp_path)
    assert rc == 0 and cpu > 0.1  # importing tandem alone takes more
    assert "tandem eval --help" in log.read_text() and "--jobs" in log.read_text()
    rc, _ = rp.run_subprocess(("eval", "--objects", "3"), log, tmp_path)
    assert rc == 2


def test_ctrl_c_under_jobs_drops_the_commands_not_started(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _fake_checkpoints(tmp_path, schedulers=("ours",))

    class Interrupted(_LoggingRunner):
        def __call__(self, argv, log, cwd=Path(".")):
            if len(self.calls) == 0:
                self.calls.append(tuple(argv))
                raise KeyboardInterrupt
            return super().__call__(argv, log, cwd)

    runner = Interrupted()
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(_args(tmp_path, reuse=True, methods=("expert", "ours"), jobs=2), "r", "abc", runner, False)
    assert len(runner.calls) <= 3  # of the eval stage's 8: the one interrupted, and what was running beside it


@pytest.mark.parametrize("task", ["table1", "slots", "approach"])
def test_every_ship_of_a_from_scratch_run_replaces_what_its_own_tree_holds(tmp_path, task):
    """A from-scratch run ships into its own tree, and some ships go where an earlier stage put a
    checkpoint (Table 1's start-bank bi_pick_place over the ship stage's), or rerun after an
    upstream stage did: ship-skill and ship-baseline refuse a filled folder without --overwrite."""
    stages = rp.build_stages(_args(tmp_path, task=task), "tandem reproduce", "abc")
    ships = [s.argv for st in stages for s in st.steps if s.argv[0] in ("ship-skill", "ship-baseline")]
    assert ships and all("--overwrite" in argv for argv in ships), [a for a in ships if "--overwrite" not in a]


def test_jobs_run_the_demos_stages_commands_at_once(tmp_path):
    """The experts' demo files do not read each other: with --jobs 2 the demos stage runs two
    gen-demos at a time (both tasks), while a training stage runs one command at a time."""
    from tqdm import tqdm

    for task in ("table1", "slots"):
        stages = {s.name: s for s in rp.build_stages(_args(tmp_path, task=task), "tandem reproduce", "abc")}
        for name, at_once in (("demos", 2), ("schedulers", 1)):
            stage = stages[name]
            assert len(stage.steps) > 1
            planned = rp.Planned(stage, False, [True] * len(stage.steps), [None] * len(stage.steps))
            runner, state = _LoggingRunner(), tmp_path / task / name
            state.mkdir(parents=True)
            with tqdm(disable=True) as bar:
                record, stop = rp._run_stage(planned, state, tmp_path, runner, bar, [], jobs=2)
            assert runner.most_at_once == at_once, (task, name)
            if name == "demos":
                assert not stop and all(s["status"] == "ran" for s in record["steps"])


def test_the_slot_summary_refuses_records_of_another_run_than_its_eval_json(tmp_path):
    """Records cut short, or of another run (another mean ED), beside an eval JSON: the table
    would mix the JSON's means with the records' ratios, so it is refused naming both files."""
    from tandem.results.slots import summarise

    stat = {"mean": 1.0, "std": 0.0}
    rec = {"seed": 0, "layout": 0, "success": True, "ed": 5.0, "schedule": [[], []]}
    two = json.dumps(rec) + "\n" + json.dumps(dict(rec, seed=1)) + "\n"  # one episode of each of two seeds
    for n, seeds, ed, ok in ((2, 1, 5.0, False), (1, 1, 6.0, False), (1, 1, 5.0, True), (1, 2, 5.0, True)):
        d = {"sr": stat, "cp": stat, "ed": {"mean": ed, "std": 0.0}, "two_at_once": stat, "episodes": n, "seeds": seeds}
        (tmp_path / "ours_1obj.json").write_text(json.dumps(d))
        (tmp_path / "ours_1obj_records.jsonl").write_text(json.dumps(rec) + "\n" if seeds == 1 else two)
        if ok:
            assert summarise(tmp_path)["1obj"]["methods"]["ours"]["ed"]["mean"] == 5.0
            continue
        with pytest.raises(ConfigError, match=r"ours_1obj_records.jsonl' holds 1 episodes .*ours_1obj.json' says"):
            summarise(tmp_path)


def test_the_slot_summary_refuses_eval_jsons_of_another_method_task_or_layout_stream(tmp_path):
    """Each eval JSON is of the method and task its file name says, and all are of the same
    layouts: the ratios pair episodes by (seed, layout)."""
    from tandem.results.slots import summarise

    stat = {"mean": 1.0, "std": 0.0}
    rec = {"seed": 0, "layout": 0, "success": True, "ed": 1.0, "schedule": [[], []]}

    def write(name, **fields):
        d = {"sr": stat, "cp": stat, "ed": stat, "two_at_once": stat, "split": "eval", "first_seed": 0} | fields
        (tmp_path / f"{name}_2obj_sides.json").write_text(json.dumps(d))
        (tmp_path / f"{name}_2obj_sides_records.jsonl").write_text(json.dumps(rec) + "\n")

    write("ours", method="ours", objects=2, layouts="sides")
    write("sequential", method="sequential", objects=2, layouts="sides")
    assert "ours/sequential" in summarise(tmp_path)["2obj_sides"]["ratios"]
    write("sequential", method="sequential", objects=2, layouts="mixed")
    with pytest.raises(ConfigError, match=r"holds \{'layouts': 'mixed'\}, but its name says"):
        summarise(tmp_path)
    write("sequential", method="sequential", objects=2, layouts="sides", split="validation")
    with pytest.raises(ConfigError, match="accepted eval JSONs of the same layouts"):
        summarise(tmp_path)


def test_table_rows_follow_the_method_registrys_order_then_names():
    from tandem.results.table import METHOD_ORDER, table_grid

    names = ["zzz-new", "sequential", "rl-scratch", "ours", "expert", "aaa-new"]
    rows = [_eval_row(m, 1, 0.5, 0.5, 5.0) for m in names]
    _, body = table_grid(rows)
    got = [line[0] for line in body]
    known = [m for m in METHOD_ORDER if m in names]
    assert got == [*known, "aaa-new", "zzz-new"]  # registered ones in its order, then others by name
    assert METHOD_ORDER.index("expert") < METHOD_ORDER.index("ours") < METHOD_ORDER.index("rl-scratch")
