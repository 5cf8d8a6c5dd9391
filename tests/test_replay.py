"""Replays in the browser (uam_baselines.report.replay, uam-demo --html, uam-compare --replays).

The recorder keeps what the simulator did; the page is one self-contained file; in a real
headless browser (Debian's chromium driven by Playwright, skipped cleanly without them) it
loads with no console error and no request, seeking to step t draws the aircraft at the
recorded positions (read back through window.uamReplay), losses of separation are circled and
a screenshot is not blank. A failure of a uam-compare table is flown again, found by its seeded
scenario, and ends as the table's record does.
"""

import csv
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main

from uam.params import SectorParams, StreamParams, TrafficParams
from uam.render import scene
from uam.stream import sample_stream
from uam.stream_env import MergeStreamEnv
from uam_baselines.controllers.registry import STREAM, make_controller
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, scenarios_for
from uam_baselines.report.compare import compare
from uam_baselines.report.replay import FORMAT, episode_env, record, write_html

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
SIZE, HALF = 640, 2000.0  # the page's canvas [CSS px] and the half side of the sector it draws [m]
BG = (250, 250, 247)  # the canvas background (#fafaf7)


def fly_recorded(name: str, cond: Condition, episode: int = 0):
    """The replay of ``name`` on episode ``episode`` of ``cond``, with the simulator's own
    positions at every step (read straight from the env, beside the recorder)."""
    ctl = make_controller(name, sector=cond.sector)
    env = episode_env(ctl, cond.traffic, **cond.env_kwargs)
    (sc,) = scenarios_for(cond, episode, episode + 1)
    truth = []

    def observe(env, commands):
        s = scene(env.sim)
        truth.append((env.sim.time, s.index + 1, s.x, s.y, s.speed))

    replay, flight = record(ctl, env, sc, observe)
    return replay, flight, truth, sc, ctl


def fly_stream(name: str, demand: float, seconds: float, accel=None):
    ctl = make_controller(name, env=STREAM)
    stream = StreamParams(demand=demand, slots=10, horizon=seconds)
    env = MergeStreamEnv(stream=stream, accel=accel)
    sc = sample_stream(np.random.default_rng([0, 0]), stream, env.traffic, env.sector)
    return record(ctl, env, sc)


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """Replays of the paper's env (a collision; and under blockage and acceleration limits),
    of a decentralized controller through the ParallelEnv, and of a stream with losses."""
    d = tmp_path_factory.mktemp("pages")
    out = {}
    out["collision"] = fly_recorded("none", Condition(seed=0, episodes=1))[0]
    out["accel"] = fly_recorded("tbs", Condition(seed=2023, episodes=4, blocked="random", accel=1.0), 3)[0]
    out["decentralized"] = fly_recorded("d2ma", Condition(seed=0, episodes=1))[0]
    out["stream"] = fly_stream("none", 1200.0, 120.0)[0]
    out["mixed"] = fly_recorded("none", Condition(seed=2023, episodes=1, vehicles="bluesky", accel=1.0))[0]
    return {k: (write_html(r, d / f"{k}.html"), r) for k, r in out.items()}


# -- the recording ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["none", "fcfs", "d2ma"])
def test_recorded_positions_are_the_simulators(name):
    replay, flight, truth, _, _ = fly_recorded(name, Condition(seed=0, episodes=1))
    assert replay["format"] == FORMAT and len(replay["frames"]) == len(truth)
    for f, (t, ids, x, y, v) in zip(replay["frames"], truth):
        assert f["t"] == t and f["id"] == ids.tolist()
        np.testing.assert_allclose(f["x"], x, atol=0.006)
        np.testing.assert_allclose(f["y"], y, atol=0.006)
        np.testing.assert_allclose(f["v"], v, atol=0.006)
    assert [f["t"] for f in replay["frames"]] == list(range(len(truth)))  # a frame every second, from the reset
    n_cmd = sum(len(f["cmd"]) for f in replay["frames"])
    assert n_cmd == flight.n_commands == replay["outcome"]["commands"]
    for f in replay["frames"]:
        for c in f["cmd"]:
            assert c["d"] in (-1, 1) and c["id"] == c["col"] + 1 and isinstance(c["ok"], bool)


def test_collision_is_recorded_as_a_pair_within_the_inner_boundary(pages):
    _, r = pages["collision"]
    los = [(k, p) for k, f in enumerate(r["frames"]) for p in f["los"]]
    assert los and all(k == len(r["frames"]) - 1 for k, _ in los)  # the paper's episode ends there
    for _, (a, b, d) in los:
        assert a < b and 0 <= d <= 75.0
    assert r["outcome"]["collision"] and r["outcome"]["label"] == "COLLISION"


def test_stream_records_aircraft_by_their_own_id_and_every_loss(pages):
    _, r = pages["stream"]
    assert r["env"] == "uam/MergeStream-v0" and r["slots"] == 10
    # an ID is one aircraft: it appears in one unbroken run of frames (a slot is reused by others)
    seen: dict[int, list[int]] = {}
    for k, f in enumerate(r["frames"]):
        for i in f["id"]:
            seen.setdefault(i, []).append(k)
    assert len(seen) > 10  # more aircraft than slots flew
    for ks in seen.values():
        assert ks == list(range(ks[0], ks[-1] + 1))
    with_loss = [f for f in r["frames"] if f["los"]]
    assert with_loss and r["outcome"]["losses"] >= 1 and all(f["w"] >= 0 for f in r["frames"])


def test_acceleration_limits_record_the_cleared_speed_and_the_blocked_aircraft(pages):
    _, r = pages["accel"]
    assert r["sector"]["accel"] == 1.0
    frames = r["frames"]
    assert all(len(f["c"]) == len(f["id"]) for f in frames)
    assert any(abs(c - v) > 1 for f in frames for c, v in zip(f["c"], f["v"]))  # accelerating toward a clearance
    blocked = {i for f in frames for i in f.get("b", [])}
    assert len(blocked) == 1


def test_a_mixed_airspace_records_each_type_and_its_radius_and_losses_by_the_pair(pages):
    _, r = pages["mixed"]
    sector = SectorParams(accel=1.0)
    sc = scenarios_for(Condition(seed=2023, episodes=1, vehicles="bluesky", accel=1.0))[0]
    assert r["types"] == {str(k + 1): t.name for k, t in enumerate(sc.vehicles)}
    assert r["radii"] == {str(k + 1): pytest.approx(t.separation(sector), abs=0.01) for k, t in enumerate(sc.vehicles)}
    assert len(set(r["radii"].values())) > 1  # more than one size flies
    losses = [(a, b, d) for f in r["frames"] for a, b, d in f["los"]]
    assert losses  # no control: some pair loses its separation
    for a, b, d in losses:
        assert d <= 0.5 * (r["radii"][str(a)] + r["radii"][str(b)]) + 0.01
    assert pages["collision"][1]["radii"] is None


@pytest.mark.parametrize("name", ["none", "fcfs", "d2ma"])
def test_a_replay_ends_as_the_evaluators_record_of_the_same_scenario(name):
    cond = Condition(seed=2023, episodes=6, blocked="random")
    ctl = make_controller(name, sector=cond.sector)
    recs = evaluate(ctl, scenarios_for(cond), env_kwargs=cond.env_kwargs)
    for k, rec in enumerate(recs):
        replay, flight, *_ = fly_recorded(name, cond, k)
        o = replay["outcome"]
        assert (o["success"], o["length"], o["commands"], o["invalid"]) == (
            rec["success"],
            rec["length"],
            rec["n_actions"],
            rec["n_invalid"],
        ), (name, k)


def test_the_page_is_self_contained_and_carries_the_replay(pages):
    path, r = pages["decentralized"]
    text = path.read_text()
    assert not re.search(r"https?://", text), "the page names a network address"
    assert not re.search(r"<(script|img|iframe)[^>]*\bsrc=", text) and 'rel="stylesheet"' not in text
    m = re.search(r'<script type="application/json" id="uam-replay-data">(.*?)</script>', text, re.S)
    assert json.loads(m.group(1)) == json.loads(json.dumps(r))


def evil_page(tmp_path, pages) -> Path:
    """A page whose title and controller name are markup."""
    _, r = pages["collision"]
    evil = dict(r, title="</script><script>window.pwned = 1</script><!--", controller="<b>x</b>")
    return write_html(evil, tmp_path / "evil.html")


def test_a_name_with_markup_cannot_end_the_data(tmp_path, pages):
    text = evil_page(tmp_path, pages).read_text()
    assert text.count("</script>") == 2  # the data's and the player's, nothing from the name


# -- in a real browser ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the test extra)")
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield b
        b.close()


class Page:
    """A replay page open in the browser, with its console messages, errors and requests."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1200, "height": 950})
        self.console, self.requests = [], []
        self.page.on("console", lambda m: self.console.append((m.type, m.text)))
        self.page.on("pageerror", lambda e: self.console.append(("pageerror", str(e))))
        self.page.on("request", lambda q: self.requests.append(q.url))
        self.page.on("dialog", lambda d: (self.console.append(("dialog", d.message)), d.dismiss()))
        self.page.goto(path.resolve().as_uri())
        self.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10_000)

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def canvas(self) -> np.ndarray:
        from PIL import Image

        png = self.page.locator("#sector").screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

    def close(self):
        self.page.close()


@pytest.fixture
def opened(browser):
    made = []

    def open_(path):
        made.append(Page(browser, path))
        return made[-1]

    yield open_
    for p in made:
        p.close()


@pytest.mark.parametrize("kind", ["collision", "accel", "decentralized", "stream", "mixed"])
def test_page_loads_with_no_console_error_and_no_request(opened, pages, kind):
    path, r = pages[kind]
    page = opened(path)
    assert page.js("window.uamReplay.frames") == len(r["frames"])
    page.js("window.uamReplay.seek(1e9)")  # the last step: every mark drawn at least once
    page.js("window.uamReplay.setZoom(4)")
    assert not [m for m in page.console if m[0] in ("error", "pageerror", "warning", "dialog")], page.console
    assert page.requests == [path.resolve().as_uri()], page.requests
    assert page.page.title() == r["title"]


@pytest.mark.parametrize("kind", ["collision", "accel", "decentralized", "stream"])
def test_seeking_to_step_t_draws_the_recorded_positions(opened, pages, kind):
    path, r = pages[kind]
    page = opened(path)
    frames = r["frames"]
    drawn = page.js(
        "(ts) => ts.map((t) => [window.uamReplay.seek(t), window.uamReplay.time(), window.uamReplay.positions()])",
        [f["t"] for f in frames],
    )
    scale = (SIZE / 2) / HALF
    for f, (t_seek, t_now, pos) in zip(frames, drawn):
        assert t_seek == t_now == f["t"]
        assert [p["id"] for p in pos] == f["id"]
        assert [p["x"] for p in pos] == f["x"] and [p["y"] for p in pos] == f["y"]
        assert [p["speed"] for p in pos] == f["v"]
        if "c" in f:
            assert [p["cleared"] for p in pos] == f["c"]
        hit = {i for pair in f["los"] for i in pair[:2]}
        assert {p["id"] for p in pos if p["hit"]} == hit
        for p in pos:
            assert p["px"] == pytest.approx(SIZE / 2 + p["x"] * scale) and p["py"] == pytest.approx(
                SIZE / 2 - p["y"] * scale
            )
    # between two steps the page shows the earlier one
    k = len(frames) // 2
    assert page.js(f"window.uamReplay.seek({frames[k]['t'] + 0.5})") == frames[k]["t"]
    assert page.js("window.uamReplay.frame()") == k


def test_screenshot_shows_the_sector_aircraft_and_the_circled_loss(opened, pages):
    path, r = pages["collision"]
    page = opened(path)
    last = len(r["frames"]) - 1
    page.js(f"window.uamReplay.step({last - 1})")  # just before the collision: no red anywhere
    before = page.canvas()
    page.js(f"window.uamReplay.step({last})")
    after = page.canvas()
    assert after.std() > 10 and before.std() > 10, "blank canvas"

    def red(img):
        return int(((img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)).sum())

    assert red(before) == 0 and red(after) > 100
    f, scale = r["frames"][last], (SIZE / 2) / HALF
    for i, x, y in zip(f["id"], f["x"], f["y"]):  # each aircraft's dot is where it was, to scale
        px, py = round(SIZE / 2 + x * scale), round(SIZE / 2 - y * scale)
        assert tuple(after[py, px]) != BG, (i, x, y)


def test_controls_play_scrub_and_change_speed(opened, pages):
    path, r = pages["decentralized"]
    page = opened(path)
    page.page.locator("#scrub").fill("10")
    assert page.js("window.uamReplay.frame()") == 10
    page.page.select_option("#rate", "100")
    page.page.click("#play")
    assert page.js("window.uamReplay.playing()")
    page.page.wait_for_function("window.uamReplay.time() >= 30", timeout=5_000)
    page.page.click("#play")
    assert not page.js("window.uamReplay.playing()")
    t = page.js("window.uamReplay.time()")
    page.page.keyboard.press("ArrowRight")
    assert page.js("window.uamReplay.time()") == t + 1
    box = page.page.locator("#timeline").bounding_box()  # the timeline seeks where it is clicked
    page.page.mouse.click(box["x"] + 28, box["y"] + 30)
    assert page.js("window.uamReplay.frame()") == 0


def test_markup_in_a_name_is_shown_as_text(opened, tmp_path, pages):
    page = opened(evil_page(tmp_path, pages))
    assert page.js("window.pwned === undefined")
    assert page.js("document.querySelector('h1').textContent").startswith("</script>")
    assert not [m for m in page.console if m[0] in ("error", "pageerror")], page.console


# -- the commands ---------------------------------------------------------------------------------


def demo(*args, cwd=None):
    """uam-demo in this process (tests/inprocess.py)."""
    return run_main("demo", *args, cwd=cwd)


def page_data(path: Path) -> dict:
    m = re.search(r'id="uam-replay-data">(.*?)</script>', path.read_text(), re.S)
    return json.loads(m.group(1))


def test_demo_html_writes_only_the_page(tmp_path):
    r = demo("--html", "r.html", "--blocked", "--accel", "1", "--seed", "2023", "--episode", "3", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "r.html").exists() and not (tmp_path / "replay.gif").exists()
    assert r.stdout.startswith("FCFS: ") and r.stdout.strip().endswith("replay written to r.html")
    d = page_data(tmp_path / "r.html")
    assert d["sector"]["accel"] == 1.0 and any("b" in f for f in d["frames"])
    assert any("uam-demo --html r.html --blocked --accel 1 --seed 2023 --episode 3" in n for n in d["notes"])


def test_demo_stream_html(tmp_path):
    out = tmp_path / "s.html"
    r = demo("--stream", "--demand", "900", "--seconds", "60", "--html", out, "--out", tmp_path / "s.gif")
    assert r.returncode == 0, r.stderr[-2000:]
    assert out.exists() and (tmp_path / "s.gif").exists() and "aircraft entered" in r.stdout
    assert page_data(out)["env"] == "uam/MergeStream-v0"


BAD = [
    (["--html", "{d}/r.txt"], "--html", "r.txt"),
    (["--html", "{d}/nowhere/r.html"], "--html", "nowhere"),
    (["--html", "{d}"], "--html", None),
    (["--html", "/proc/r.html"], "--html", "/proc"),
    (["--stream", "--html", "{d}/r.htm"], "--html", None),
    (["--entry-speed", "80", "--entry-aircraft", "11"], "--entry-aircraft", None),
    (["--entry-speed", "200"], "--entry-speed", None),
    (["--entry-aircraft", "3"], "--entry-aircraft", None),
    (["--accel", "0"], "--accel", None),
    (["--episode", "-1"], "--episode", None),
    (["--stream", "--blocked"], "--blocked", None),
]


@pytest.mark.parametrize("args, flag, names", BAD, ids=[" ".join(a) for a, _, _ in BAD])
def test_bad_value_exits_2_with_one_line_naming_the_flag(tmp_path, monkeypatch, capsys, args, flag, names):
    from uam_scripts.demo import main

    monkeypatch.chdir(tmp_path)
    args = [a.replace("{d}", str(tmp_path)) for a in args]
    with pytest.raises(SystemExit) as e:
        main([*(["--html", "ok.html"] if "--html" not in args else []), *args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2 and len(lines) == 1 and flag in lines[0], err
    if names:
        assert names in lines[0], lines[0]
    assert not list(tmp_path.rglob("*.html")) and not list(tmp_path.rglob("*.gif"))


def test_compare_replays_its_failures_and_links_them(tmp_path):
    cond = Condition(traffic=TrafficParams(), seed=2023, episodes=12, blocked="random", label="blocked")
    res = compare(
        ["none", "fcfs"], tmp_path, workers=1, progress=False, condition=cond, replays=2, demo_flags=["--blocked"]
    )
    md = (tmp_path / "summary.md").read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["replays"] == res["replays"]
    recs = {}
    with open(tmp_path / "episodes.csv") as f:
        for row in csv.DictReader(f):
            recs.setdefault(row["controller"], []).append(row)
    for c, got in res["replays"].items():
        fails = [int(r["episode"]) for r in recs[c] if r["success"] == "False"][:2]
        assert [p["episode"] for p in got] == fails and all(p["matches"] for p in got), (c, got)
        row = next(line for line in md.splitlines() if line.startswith(f"| {'NoAction' if c == 'none' else 'FCFS'} |"))
        for p in got:
            assert (tmp_path / p["file"]).exists() and f"]({p['file']})" in row
            d = page_data(tmp_path / p["file"])
            length = next(int(r["length"]) for r in recs[c] if int(r["episode"]) == p["episode"])
            assert d["outcome"]["length"] == length and not d["outcome"]["success"]
            assert any(f"--seed 2023 --episode {p['episode']} --blocked" in n for n in d["notes"])
    assert res["replays"]["none"], "no failure to replay: pick a harder condition"


def test_compare_cli_replays_and_the_demo_flies_the_same_failure(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.compare", "--controllers", "none", "--episodes", "8", "--workers", "1",
         "--replays", "1", "--blocked", "--out", str(tmp_path / "c"), "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "replays/ (1 pages of failures)" in r.stdout
    (page,) = (tmp_path / "c" / "replays").glob("*.html")
    d = page_data(page)
    again = next(n for n in d["notes"] if n.startswith("fly it again: ")).removeprefix("fly it again: uam-demo ")
    args = again.split()
    args[args.index("--html") + 1] = str(tmp_path / "again.html")
    r2 = demo(*args)
    assert r2.returncode == 0, r2.stderr[-2000:]
    d2 = page_data(tmp_path / "again.html")
    assert d2["frames"] == d["frames"] and d2["outcome"]["text"] == d["outcome"]["text"]
