"""The report of the shared smoke run: states described, figures of their stated
size, forecasts of held-out pushes, report.html self-contained; the automaton's DOT and layouts."""

from __future__ import annotations

import base64
import dataclasses
import html
import html.parser
import io
import json
import math
import re
import shutil

import numpy as np
import pytest
from PIL import Image

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ReportConfig
from experiments.events import state_frames
from experiments.report import automaton
from experiments.report.forecasts import ROWS, held_out_forecasts
from experiments.report.gallery import thumb_caption
from experiments.report.markdown import scene_frame
from experiments.report.states import (
    _tilt_of_pose,
    describe_states,
    label_key,
    mean_pose,
    short_text,
)

WORDS = (
    "resting",
    "sliding forward",
    "sliding back",
    "tilting over",
    "tilting back",
    "leaning over",
    "tipped back",
    "falling over",
    "fallen over",
    "not visited",
)


def _load(out):
    summary = json.loads((out / "summary.json").read_text())
    states = json.loads((out / "states.json").read_text())["states"]
    machine = cx.Machine.from_json((out / "machine.json").read_text())
    return summary, states, machine


def test_every_figure_exists_is_a_valid_image_of_its_stated_size_with_a_caption(smoke):
    _, out, _ = smoke
    summary, _, _ = _load(out)
    figs = {f["file"]: f for f in summary["figures"]}
    expected = {"iterations.png", "outcomes.png", "frame.png", "push.gif", "machine.png"}
    expected |= {"gallery.png", "forecast_best.png", "forecast_median.png", "forecast_worst.png"}
    assert expected <= set(figs)
    report = (out / "report.md").read_text()
    for name, f in figs.items():
        with Image.open(out / name) as im:
            im.verify()
        with Image.open(out / name) as im:
            assert im.size == (f["width"], f["height"]), name
        text = f["caption"]
        assert text and "\n" not in text and text.endswith("."), name
        assert f"]({name})" in report and f"*{text}*" in report, name
    assert set(figs) <= set(summary["files"])


def test_states_are_described_from_their_events(smoke):
    config, out, _ = smoke
    summary, states, machine = _load(out)
    ds = mp.load_dataset(out / "dataset.npz")
    train = json.loads((out / "events.json").read_text())["train"]
    assert [s["q"] for s in states] == list(range(machine.n_states))
    assert {s["description"] for s in states} <= set(WORDS)
    # every training frame is in one state, every event enters one state with its output
    assert sum(s["frames"] for s in states) == sum(int(ds.length[i]) + 1 for i in train)
    assert sum(sum(s["entry_outputs"].values()) for s in states) == summary["n_events"]
    for s in states:
        assert sum(s["outcomes"].values()) == s["pushes"] <= len(train)
        assert set(s["outcomes"]) <= set(mp.OUTCOMES)
        assert len(s["pose"]) == 6 and len(s["finger"]) == 3 and len(s["joints"]) == 5
        if s["leads_to"] != "mixed":  # the outcome of at least 2/3 of its pushes
            assert 3 * s["outcomes"][s["leads_to"]] >= 2 * s["pushes"]
        else:
            assert all(3 * n < 2 * s["pushes"] for n in s["outcomes"].values())
    # push 0's first state, at rest: entered mostly with "no movement", described so, at t = 0
    rest = int(machine.quantize(state_frames(ds, config.events, 0)[:1])[0])
    assert states[rest]["description"] == "resting"
    assert max(states[rest]["entry_outputs"], key=states[rest]["entry_outputs"].get) == "0"
    assert states[rest]["first_time_s"] == 0.0  # every push starts there
    # "tilting over" only for states whose frames are tilted forward on average
    tilting = [s for s in states if s["description"] == "tilting over"]
    assert tilting and all(s["mean_tilt_rad"] > 0.1 for s in tilting)
    # the same numbers from the function (states.json is what it returns)
    again = describe_states(machine, ds, config, train)
    assert [a.to_dict() for a in again] == json.loads(json.dumps(states))


def test_a_leaning_state_is_drawn_and_captioned_at_the_mean_tilt_of_its_frames(smoke_states):
    _, _, infos = smoke_states
    leaning = [i for i in infos if i.frames and i.mean_tilt_rad > 0.2]
    assert leaning  # the smoke pushes tilt and flip the polyflap
    for info in leaning:
        assert _tilt_of_pose(np.asarray(info.pose)) == pytest.approx(info.tilt_rad, abs=1e-9)
        assert info.tilt_rad == pytest.approx(info.mean_tilt_rad, abs=0.15)
        assert f"θ {info.mean_tilt_rad:+.2f} rad" in thumb_caption(info)


def test_an_upright_state_is_captioned_plus_zero_not_minus_zero(smoke_states):
    _, _, infos = smoke_states
    upright = dataclasses.replace(next(i for i in infos if i.frames), mean_tilt_rad=-0.001)
    assert "θ +0.00 rad" in thumb_caption(upright) and "θ +0.00 rad" in short_text(upright)


def test_mean_pose_averages_rotations_without_wrapping():
    a = np.array([0.1, 0.2, 0.0, 0.0, 0.0, math.pi - 0.1])
    b = np.array([0.3, 0.2, 0.0, 0.0, 0.0, -math.pi + 0.1])
    m = mean_pose(np.stack([a, b]))
    np.testing.assert_allclose(m[:3], [0.2, 0.2, 0.0], atol=1e-12)
    assert abs(abs(m[5]) - math.pi) < 1e-9  # the two yaws 0.2 rad apart across ±π, not 0


def test_forecasts_show_the_held_out_truth_ranked_best_to_worst(smoke):
    config, out, _ = smoke
    summary, _, _ = _load(out)
    ranks = summary["forecasts"]
    assert [r["rank"] for r in ranks] == ["best", "median", "worst"]
    ll = [r["open_loop_log_likelihood_per_step"] for r in ranks]
    assert ll[0] >= ll[1] >= ll[2]
    folds = json.loads((out / "events.json").read_text())["folds"]
    for r in ranks:
        assert r["push"] in folds[r["fold"]]  # scored by the machine that held it out
    ds = mp.load_dataset(out / "dataset.npz")
    from experiments.stages import load_run

    fcs = held_out_forecasts(config, out, ds, load_run(out).events)
    assert [f.summary() for f in fcs] == ranks
    for f in fcs:
        t = int(ds.length[f.push])
        assert f.rows.shape == (len(ROWS), t)
        np.testing.assert_array_equal(f.rows[0], ds.output_symbols[f.push, :t])
        np.testing.assert_array_equal(f.tilt, ds.tilt[f.push, : t + 1])
        assert ((f.rows >= 0) & (f.rows < len(mp.LABELS))).all()
        ok = ~np.isnan(f.tilt_open_loop)
        assert ok.any() and (np.abs(f.tilt_open_loop[ok]) <= math.pi).all()


def test_forecast_tilt_curve_uses_the_backed_off_table_of_the_open_loop_row(smoke, tmp_path):
    """With half of every fold machine's (q, x) pairs removed, the open loop meets unseen pairs:
    the raster's row is scored with the backed-off table, and the tilt curve must follow that
    same table (with the raw one its belief would lose its mass there: NaN under a filled row)."""
    config, out, _ = smoke
    run = tmp_path / "run"
    shutil.copytree(out, run)
    for path in run.glob("folds/*/machine.json"):
        d = json.loads(path.read_text())
        t = d["transitions"]
        keep = [(q + x) % 2 == 0 for q, x in zip(t["q"], t["x"], strict=True)]
        for k in ("q", "x", "y", "next_q", "count"):
            t[k] = [v for v, kept in zip(t[k], keep, strict=True) if kept]
        path.write_text(json.dumps(d))
    from experiments.stages import load_run

    assert config.evaluation.backoff != "none"
    row = next(r for r, (name, _, _) in enumerate(ROWS) if name == "CrySSMEx open loop")
    ds = mp.load_dataset(run / "dataset.npz")
    for f in held_out_forecasts(config, run, ds, load_run(run).events):
        assert not f.no_mass[row].all()
        np.testing.assert_array_equal(~np.isnan(f.tilt_open_loop), ~f.no_mass[row])


class _Page(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.images: dict[str, str] = {}  # figure file -> its <img> src
        self.figure: str | None = None
        self.refs: list[str] = []
        self.state_groups: set[int] = set()
        self.titles = 0
        self.data = ""
        self._in_data = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href", "xlink:href"):
            if k in a:
                self.refs.append(a[k])
        if tag == "figure":
            self.figure = a.get("data-file")
        if tag == "img" and self.figure:
            self.images[self.figure] = a["src"]
        if tag == "g" and (a.get("id") or "").startswith("state-q"):
            self.state_groups.add(int(a["id"][7:]))
        if tag == "title":
            self.titles += 1
        self._in_data = tag == "script" and a.get("id") == "state-data"

    def handle_data(self, data):
        if self._in_data:
            self.data += data

    def handle_endtag(self, tag):
        if tag == "figure":
            self.figure = None
        if tag == "script":
            self._in_data = False


def test_report_html_embeds_every_figure_and_every_state(smoke):
    _, out, _ = smoke
    summary, states, machine = _load(out)
    page = _Page()
    page.feed((out / "report.html").read_text())
    figs = {f["file"] for f in summary["figures"]}
    assert set(page.images) == figs - {"machine.png"}  # the automaton is the inline SVG
    for name, src in page.images.items():
        head, b64 = src.split(",", 1)
        assert head.startswith("data:image/"), name
        assert base64.b64decode(b64) == (out / name).read_bytes(), name
    assert all(r.startswith(("data:", "#")) for r in page.refs), "nothing fetched from outside"
    text = re.sub(r'xmlns(:\w+)?="[^"]*"', "", (out / "report.html").read_text())
    assert "http" not in text  # no URL left once the SVG's namespace names are taken out
    body = (out / "report.html").read_text()
    for f in summary["figures"]:  # each caption once, under its figure (not again as a line)
        assert body.count(html.escape(f["caption"], quote=False)) == 1, f["file"]
    drawn = set(range(machine.n_states))  # the smoke machine is small: every state drawn
    assert page.state_groups == drawn and page.titles >= len(drawn)
    hover = json.loads(page.data)
    assert {int(q) for q in hover} == drawn
    for q, d in hover.items():
        assert d["text"].startswith(states[int(q)]["description"])
        with Image.open(io.BytesIO(base64.b64decode(d["img"].split(",", 1)[1]))) as im:
            assert im.size == (240, 180)


@pytest.fixture(scope="module")
def smoke_states(smoke):
    config, out, _ = smoke
    machine = cx.Machine.from_json((out / "machine.json").read_text())
    ds = mp.load_dataset(out / "dataset.npz")
    train = json.loads((out / "events.json").read_text())["train"]
    return config, machine, describe_states(machine, ds, config, train)


@pytest.mark.parametrize("kind", ["moore", "mealy"])
def test_dot_reads_the_machine_as_asked(smoke_states, kind):
    _, machine, infos = smoke_states
    edges = automaton.machine_edges(machine)
    states = list(range(machine.n_states))
    dot = automaton.automaton_dot(infos, edges, states, kind=kind, initial=0, fallen=1.2)
    assert dot.startswith(f"digraph {kind} {{")
    for q in states:
        assert f"  q{q} [label=" in dot
    entry = [ln for ln in dot.splitlines() if "[label=" in ln and "->" not in ln]
    assert all(("\\nentered: " in ln) == (kind == "moore") for ln in entry)  # Moore: outputs
    total = {q: sum(e.count for e in edges if e.q == q) for q in states}
    for e in edges:
        assert e.prob == pytest.approx(e.count / total[e.q])
        if e.q != e.q2:
            line = next(ln for ln in dot.splitlines() if f"q{e.q} -> q{e.q2} " in ln)
            assert ('style="dashed"' in line) == (e.leave < automaton.RARE)
            assert ("label=" in line) == (e.leave >= automaton.LABELLED)
    for q in states:  # the shares of the events leaving q add up to 1
        out_edges = [e.leave for e in edges if e.q == q and e.q2 != q]
        if out_edges:
            assert sum(out_edges) == pytest.approx(1.0)


def test_outputs_are_named_not_coded(smoke_states):
    _, machine, infos = smoke_states
    visited = [i for i in infos if i.entry_outputs]
    for info in visited:
        text = automaton._entry_text(info)
        top = max(info.entry_outputs, key=lambda k: (info.entry_outputs[k], k))
        assert mp.LABEL_NAMES[[label_key(y) for y in range(len(mp.LABELS))].index(top)] in text
        assert not re.search(r"[+-]\d", text)  # no label codes such as +0.5 or -1
    for e in automaton.machine_edges(machine):
        mealy = automaton._edge_text(e, "mealy")
        assert all(mp.LABEL_NAMES[y] + ":" in mealy for y in e.by_output)
        assert automaton._edge_text(e, "mealy", short=True).rsplit(" ", 1)[0] in mp.LABEL_NAMES


def _listed(label: str) -> set[int]:
    """The numbers a label's runs list ("t 4-6,10" -> {4, 5, 6, 10}), before any "…"."""
    found = set()
    for a, b in re.findall(r"(\d+)(?:-(\d+))?", label.split("…")[0]):
        found |= set(range(int(a), int(b or a) + 1))
    return found


def test_edge_symbols_are_written_by_their_parts(smoke, smoke_states):
    """The smoke run's symbol is the time step alone (code t - 1): machine.dot's edges list
    1-based steps, "t 1-5", not the codes, a Moore box too, and the report says so."""
    config, out, _ = smoke
    _, machine, _ = smoke_states
    assert list(mp.decode_inputs([0], config.encoding, config.push)) == ["time_step"]
    text = automaton.symbols_text(config.encoding, config.push)
    dot = (out / "machine.dot").read_text().splitlines()
    edges = {(e.q, e.q2): e for e in automaton.machine_edges(machine)}
    seen = 0
    for line in dot:
        m = re.match(r"  q(\d+) -> q(\d+) ", line)
        if not m:
            continue
        e = edges[int(m[1]), int(m[2])]
        tip = re.search(r'tooltip="[^"]*; input symbols ([^"]*)"', line)[1]
        assert tip.startswith("t ") and _listed(tip) <= {x + 1 for x in e.inputs}  # not {x}
        assert min(e.inputs) + 1 in _listed(tip)
        if "label=" in line:  # Mealy: "output: t ..." a line
            assert all(f"{mp.LABEL_NAMES[y]}: t " in line for y in e.by_output)
        moore = automaton._edge_text(e, "moore", inputs_text=text)
        assert moore == f"[{tip}] {e.prob if e.q == e.q2 else e.leave:.2f}"
        seen += 1
    assert seen
    report = (out / "report.md").read_text()
    assert 'Input symbols are written by their parts: "t 4-9" the time steps' in report


@pytest.mark.parametrize(
    ("encoding", "codes", "label"),
    [
        (mp.EncodingConfig(position=False, speed=False, angle="none"), [3, 4, 5, 9], "t 4-6,10"),
        (
            mp.EncodingConfig(position=False, angle="none"),
            [3, 4, 5, 2 * 60 + 1, 2 * 60 + 2],
            "low t 4-6; high t 2-3",
        ),
        (
            mp.EncodingConfig(angle="bin", angle_bin_deg=10),
            [((17 * 3 + 1) * 7 + 5) * 60 + 59],
            "pos 17 medium 110-119° t 60",
        ),
        (
            mp.EncodingConfig(position=False, angle="none", time_step=False, contact_phase=True),
            [66, 67, 68, 77],
            "low phase 66, settle 1-2; medium phase 0",
        ),
        (
            mp.EncodingConfig(speed=False, angle="none"),
            [k * 60 for k in range(6)],
            "pos 0 t 1; pos 1 t 1; pos 2 t 1; … (6)",
        ),
    ],
)
def test_a_moore_edge_box_names_the_symbols_parts(encoding, codes, label):
    push = mp.PushConfig()  # 60 steps; 67 advance bins and 10 settling steps
    e = automaton.Edge(0, 1, 5, 0.2, 0.4, {2: tuple(codes)})
    text = automaton.symbols_text(encoding, push)
    assert automaton._edge_text(e, "moore", inputs_text=text) == f"[{label}] 0.40"
    assert automaton._edge_text(e, "mealy", inputs_text=text) == (
        f"{mp.LABEL_NAMES[2]}: {label}\np 0.40"
    )


def test_the_automaton_draws_each_states_main_edges_only(smoke_states):
    _, machine, _ = smoke_states
    edges = automaton.machine_edges(machine)
    states = list(range(machine.n_states))
    kept = automaton.main_edges(edges, states)
    for q in states:
        out = sorted((e for e in edges if e.q == q and e.q2 != q), key=lambda e: -e.leave)
        mine = [e for e in kept if e.q == q]
        assert len(mine) <= automaton.MAIN_EDGES and (mine[:1] == out[:1])
        assert all(e.leave >= automaton.MAIN_SHARE for e in mine[1:])


@pytest.mark.parametrize("kind", ["moore", "mealy"])
def test_the_automaton_title_is_inside_the_picture(smoke_states, tmp_path, monkeypatch, kind):
    _, machine, infos = smoke_states
    boxes, texts = [], []
    save = automaton.save_figure

    def spy(fig, path, **kw):
        boxes.append((fig.axes[0].title.get_window_extent(fig.canvas.get_renderer()), fig.bbox))
        texts.append(fig.axes[0].title.get_text())
        return save(fig, path, **kw)

    monkeypatch.setattr(automaton, "save_figure", spy)
    states = list(range(machine.n_states))
    edges = automaton.machine_edges(machine)
    automaton.draw_automaton(
        infos,
        edges,
        states,
        kind=kind,
        initial=0,
        fallen=1.2,
        positions=automaton.dynamics_positions(infos, states, edges),
        engine="dynamics",
        n_states=machine.n_states,
        png=tmp_path / "m.png",
        svg=tmp_path / "m.svg",
        dpi=80,
    )
    title, canvas = boxes[0]
    assert canvas.x0 <= title.x0 and title.x1 <= canvas.x1 and title.y1 <= canvas.y1
    # the edges are drawn and labelled by where a push goes when it leaves q, and say so
    text = " ".join(texts[0].replace("\u00a0", " ").split())
    assert f"p on an edge q → q′ and its width = {automaton.EDGE_SHARE}" in text
    labels = [
        automaton._edge_text(e, kind)
        for e in edges
        if e.q != e.q2 and e.leave >= automaton.LABELLED
    ]
    shares = {f"{e.leave:.2f}" for e in edges if e.q != e.q2}
    assert all(lab.rsplit(" ", 1)[1] in shares for lab in labels)


def test_the_report_says_what_the_automatons_edges_show(smoke):
    _, out, _ = smoke
    report = (out / "report.md").read_text()
    assert f"the p written on an edge q → q′ are {automaton.EDGE_SHARE}, the share of" in report
    assert "p(q|q)" in report


def test_the_ringed_initial_state_is_where_most_pushes_start(smoke):
    """The automaton's initial state is the commonest state of the pushes' first frames, and
    the report says how the first frames spread over the states."""
    from experiments.report.markdown import _start_text, start_counts

    config, out, _ = smoke
    machine = cx.Machine.from_json((out / "machine.json").read_text())
    ds = mp.load_dataset(out / "dataset.npz")
    starts = start_counts(machine, ds, config)
    assert starts.sum() == len(ds) and starts.shape == (machine.n_states,)
    assert _start_text(starts) in (out / "report.md").read_text()
    assert _start_text(np.array([0, 4, 0])) == "every push starts at rest in q1 (ringed)"
    assert _start_text(np.array([2, 9, 0, 2])) == (
        "the pushes' first frames, at rest, fall in 3 states (pushes per state: q1 9, q0 2, "
        "q3 2); the ring marks q1, the commonest"
    )


def test_layouts(smoke_states, monkeypatch):
    _, machine, infos = smoke_states
    states = list(range(machine.n_states))
    pos = automaton.dynamics_positions(infos, states)
    assert len(set(pos.values())) == len(states)  # no two nodes on one spot
    for a in states:
        for b in states:
            if pos[a][0] < pos[b][0]:  # columns follow the time of first entry
                assert infos[a].first_time_s <= infos[b].first_time_s
            elif pos[a][0] == pos[b][0] and pos[a][1] > pos[b][1]:  # most tilted on top
                assert infos[a].mean_tilt_rad >= infos[b].mean_tilt_rad
    edges = automaton.machine_edges(machine)
    linked = automaton.dynamics_positions(infos, states, edges)  # each column re-ordered
    assert {q: p[0] for q, p in linked.items()} == {q: p[0] for q, p in pos.items()}
    assert sorted(linked.values()) == sorted(pos.values())
    dot = automaton.automaton_dot(infos, edges, states, kind="mealy", initial=0, fallen=1.2)
    if shutil.which("dot"):
        assert set(automaton.graphviz_positions(dot)) == set(states)
    monkeypatch.setattr(automaton.shutil, "which", lambda _: None)
    assert automaton.graphviz_positions(dot) is None  # the fallback is the project's layout


def test_report_config_new_keys_are_checked():
    assert ReportConfig().layout == "auto" and ReportConfig().gallery_states == 16
    with pytest.raises(ValueError, match="gallery_states"):
        ReportConfig(gallery_states=-1)
    with pytest.raises(ValueError, match="layout"):
        ReportConfig(layout="ring")  # type: ignore[arg-type]


def test_the_scene_frame_shows_the_push_that_tilts_the_flap_furthest(smoke):
    ds = mp.load_dataset(smoke[1] / "dataset.npz")
    tilt = np.abs(ds.component("flap.tilt"))
    length = np.asarray(ds.length)
    peak = [tilt[i, : length[i] + 1].max() for i in range(len(length))]
    i = int(np.argmax(peak))
    assert peak[i] > 0.1  # the smoke grid tilts the flap
    assert scene_frame(ds, -1, -1, 0.1) == (i, int(np.argmax(tilt[i, : length[i] + 1])))
    assert scene_frame(ds, 0, 3, 0.1) == (0, 3)
    assert scene_frame(ds, 10**6, 10**6, 0.1)[1] == int(length[-1])  # clipped to the dataset
    # a push that never reaches the threshold is shown at its last frame
    assert scene_frame(ds, i, -1, peak[i] + 1.0) == (i, int(length[i]))
    with pytest.raises(ValueError, match="frame_push"):
        ReportConfig(frame_push=-2)


_HOVER_PROBE = """<script>
var out = [];
document.querySelectorAll('g[id^="state-q"]').forEach(function (g) {
  g.dispatchEvent(new MouseEvent('mousemove', {clientX: 5, clientY: 5}));
  var tip = document.getElementById('state-tip');
  out.push(g.id + '|' + tip.style.display + '|' + tip.innerHTML);
});
document.getElementById('hover-probe').textContent = JSON.stringify(out);
</script>"""


@pytest.mark.skipif(shutil.which("chromium") is None, reason="no headless chromium on PATH")
def test_report_html_hover_in_a_headless_browser(smoke, tmp_path):
    """Chromium (Debian's package) loads the page from disk, runs its script, and hovering each
    state shows that state's thumbnail and description."""
    import subprocess

    _, out, _ = smoke
    _, states, machine = _load(out)
    page = (out / "report.html").read_text()
    probe = page.replace("</body>", '<pre id="hover-probe"></pre>' + _HOVER_PROBE + "</body>")
    (tmp_path / "probe.html").write_text(probe)
    r = subprocess.run(
        [
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--dump-dom",
            (tmp_path / "probe.html").as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    dom = r.stdout
    assert f'data-hover-states="{machine.n_states}"' in dom
    probe_text = re.search(r'<pre id="hover-probe">(.*?)</pre>', dom, re.S).group(1)
    shown = json.loads(html.unescape(probe_text))
    assert len(shown) == machine.n_states
    for entry in shown:
        gid, display, inner = entry.split("|", 2)
        q = int(gid[7:])
        assert display == "block" and f"<b>q{q}</b>" in inner, entry
        assert states[q]["description"] in inner and 'src="data:image/png;base64,' in inner


def test_without_graphviz_the_report_draws_its_own_layout(
    smoke, smoke_states, tmp_path, monkeypatch
):
    """No ``dot`` on PATH: machine.dot is still written, the picture uses the project's layout
    (the SVG still has every state for the hover) and the report says how to get Graphviz."""
    from experiments.report import markdown
    from experiments.rundir import RunDir

    config, out, _ = smoke
    _, machine, infos = smoke_states
    monkeypatch.setattr(automaton.shutil, "which", lambda _: None)
    rd = RunDir(tmp_path)
    files, notes, added = [], [], []
    with rd.locked():
        _initial, n, hover = markdown._draw_automaton(
            config,
            rd,
            machine,
            mp.load_dataset(out / "dataset.npz"),
            infos,
            files,
            notes,
            lambda fig, text: added.append((fig, text)),
        )
    assert files == ["machine.dot", "machine.svg"] and n == machine.n_states
    assert (tmp_path / "machine.dot").read_text() == (out / "machine.dot").read_text()
    assert any("graphviz" in t for t in notes)
    ((fig, text),) = added
    assert fig.file == "machine.png" and "in each column by mean tilt" in text and "dot" not in text
    with Image.open(tmp_path / "machine.png") as im:
        assert im.size == (fig.width, fig.height)
    svg = (tmp_path / "machine.svg").read_text()
    assert all(f'<g id="state-q{q}">' in svg for q in hover)
    assert "by mean tilt" in svg  # the fallback's axis label
