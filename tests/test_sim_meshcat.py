"""A Meshcat recording of an episode is a self-contained HTML page that draws the scene.

Records a short MoveTo episode with `EpisodeRunner.run(..., record=...)`, checks the HTML
loads nothing from outside hosts, then screenshots it in headless Chromium (software WebGL,
no network) next to a recording of an empty Meshcat, and checks from the pixels that the
table, the robot and the props were drawn. The Panda's recording embeds its COLLADA meshes
(from example-robot-data) and draws them: a screenshot against the same recording with the
arm's meshes deleted. Chromium comes from tests/setup_browser.sh (run by `make test`).
"""

from __future__ import annotations

import re
from html.parser import HTMLParser

import msgpack
import numpy as np
import pytest
from browser import blue_mask, brown_mask, find_chromium, hsv, orange_mask, screenshot

from btmg_oc.sim.recording import compact_collada, recorded_commands

pytestmark = pytest.mark.timeout(180)

EXTERNAL = re.compile(r"^\s*(https?:)?//", re.IGNORECASE)
FLOAT_ARRAY = re.compile(r'<float_array[^>]*id="([^"]*)"[^>]*>([^<]*)</float_array>')
FETCH = re.compile(r"""\bfetch\(\s*["'`]([^"'`]*)["'`]""")


class _ResourceRefs(HTMLParser):
    """Collects the URLs that make a browser fetch something when the page loads."""

    # (tag, attribute) pairs that load a resource on page load.
    LOADING = {
        ("script", "src"),
        ("link", "href"),
        ("img", "src"),
        ("iframe", "src"),
        ("embed", "src"),
        ("object", "data"),
        ("source", "src"),
        ("video", "src"),
        ("audio", "src"),
    }

    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []
        self.inline_script_chars = 0
        self._in_script = False

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if (tag, name) in self.LOADING and value:
                self.refs.append((tag, name, value))
        self._in_script = tag == "script"

    def handle_endtag(self, tag):
        if tag == "script":
            self._in_script = False

    def handle_data(self, data):
        if self._in_script:
            self.inline_script_chars += len(data)


@pytest.fixture(scope="module")
def chromium():
    path = find_chromium()
    if path is None:
        pytest.skip("headless Chromium not found (install it with `bash tests/setup_browser.sh` as root)")
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """(scene recording, empty-Meshcat recording) HTML paths."""
    from pydrake.geometry import Meshcat

    from btmg_oc.bt.motion_nodes import MoveTo
    from btmg_oc.bt.tree import BehaviorTree
    from btmg_oc.sim.episode import EpisodeRunner
    from btmg_oc.sim.scene import Box, FreeBody, Prop, Scene

    out = tmp_path_factory.mktemp("meshcat")
    scene = Scene(
        props=(Prop("obstacle", Box((0.1, 0.3, 0.2)), (0.55, 0.0, 0.1)),),
        bodies=(FreeBody("box", Box((0.1, 0.1, 0.05)), 1.0, (0.7, 0.2, 0.025)),),
    )
    runner = EpisodeRunner(scene, meshcat=Meshcat())
    scene_html = out / "scene.html"
    runner.run(
        BehaviorTree(MoveTo("a", position="0.5;0.3;0.3", rotation="keep")), duration=2.0, seed=0, record=scene_html
    )
    empty_html = out / "empty.html"
    empty_html.write_text(Meshcat().StaticHtml())
    return scene_html, empty_html


def test_recording_is_self_contained(recordings):
    scene_html, empty_html = recordings
    assert scene_html.is_file()
    text = scene_html.read_text()
    parser = _ResourceRefs()
    parser.feed(text)
    external = [ref for ref in parser.refs if EXTERNAL.match(ref[2])]
    assert not external, f"recording loads resources from outside hosts: {external}"
    # The viewer (three.js + meshcat bundle) is inlined, not linked.
    assert parser.inline_script_chars > 500_000, parser.inline_script_chars
    # Everything the page's scripts fetch is an inline data: URL (StaticHtml replays the
    # Meshcat commands as `fetch("data:...;base64,...")`); nothing points elsewhere.
    fetched = FETCH.findall(text)
    assert fetched and all(url.startswith("data:") for url in fetched), [
        u[:60] for u in fetched if not u.startswith("data:")
    ]
    # Those inline commands hold the scene and the episode's animation.
    commands = b"".join(recorded_commands(text))
    for needle in (b"set_object", b"set_transform", b"set_animation", b"iiwa", b"table", b"obstacle", b"box"):
        assert needle in commands, f"{needle!r} missing from the recording's embedded Meshcat commands"
    assert commands.count(b"set_object") >= 5
    # An empty Meshcat embeds none of it.
    assert b"set_animation" not in b"".join(recorded_commands(empty_html.read_text()))


def test_recording_renders_scene(recordings, chromium, tmp_path):
    scene_html, empty_html = recordings
    # Separate fresh profiles: nothing cached between the two shots.
    scene = screenshot(scene_html, tmp_path / "scene.png", chromium=chromium, profile=tmp_path / "profile-scene")
    empty = screenshot(empty_html, tmp_path / "empty.png", chromium=chromium, profile=tmp_path / "profile-empty")
    assert scene.shape == empty.shape == (768, 1024, 3)
    n = scene.shape[0] * scene.shape[1]

    # The empty baseline itself rendered through WebGL: Meshcat's grey gradient background
    # and grid, not a white/black error page (which has one or two colours).
    assert len(np.unique(empty.reshape(-1, 3), axis=0)) > 50, "empty Meshcat did not render: WebGL unavailable?"
    assert 60 < empty.mean() < 245, f"empty Meshcat screenshot mean {empty.mean():.0f}: blank page?"

    # The camera is framed on the workspace: the scene covers a large part of the view (38 %
    # here; 4 % from Meshcat's default camera, which it used to keep).
    changed = (np.abs(scene.astype(int) - empty.astype(int)).max(axis=-1) > 30).mean()
    assert changed > 0.2, f"only {changed:.2%} of pixels differ from an empty Meshcat: scene not drawn or not framed"

    # And that geometry has the scene's colours, which the empty viewer lacks (it only has
    # a thin RGB axis triad): the brown table (~250k px here), the orange iiwa links and
    # free box (~6.8k px), the blue obstacle (~9.8k px); 26k, 1k and 900 from the default camera.
    for name, mask, at_least in (
        ("brown (table)", brown_mask, 0.1 * n),
        ("orange (robot)", orange_mask, 3000),
        ("blue (obstacle)", blue_mask, 3000),
    ):
        got, base = int(mask(scene).sum()), int(mask(empty).sum())
        assert got >= at_least and got >= 3 * base, (
            f"{name}: {got} pixels in the scene screenshot "
            f"(want >= {at_least:.0f} and >= 3x the {base} of an empty Meshcat)"
        )


PANDA_LINKS = ("base", *(f"panda_link{i}" for i in range(1, 8)))


@pytest.fixture(scope="module")
def panda_recordings(tmp_path_factory):
    """(Panda recording, the same recording with the arm's link meshes deleted) HTML paths:
    their difference on screen is what the Panda's meshes (example-robot-data's COLLADA files)
    drew; the peg, the table and the obstacle are in both."""
    from pydrake.geometry import Meshcat

    from btmg_oc.bt.motion_nodes import MoveTo
    from btmg_oc.bt.tree import BehaviorTree
    from btmg_oc.robot import load_robot
    from btmg_oc.sim.episode import EpisodeRunner
    from btmg_oc.sim.scene import Box, Prop, Scene

    out = tmp_path_factory.mktemp("meshcat-panda")
    panda = load_robot("panda", tool="peg45")
    scene = Scene(
        robot="panda",
        q0=tuple(panda.ready_posture),
        props=(Prop("obstacle", Box((0.1, 0.3, 0.2)), (0.55, 0.0, 0.1)),),
    )
    meshcat = Meshcat()
    runner = EpisodeRunner(scene, meshcat=meshcat)
    full = out / "panda.html"
    runner.run(BehaviorTree(MoveTo("a", position="0.5;0.2;0.3", rotation="keep")), duration=1.0, seed=0, record=full)
    (out / "panda-drake.html").write_text(meshcat.StaticHtml())  # the same page as Drake writes it
    for link in PANDA_LINKS:
        meshcat.Delete(f"/drake/visualizer/robot/panda_peg45/{link}/robot/panda_peg45/Mesh")
    without = out / "panda-without-meshes.html"
    without.write_text(meshcat.StaticHtml())
    return full, without


def _commands(html) -> bytes:
    return b"".join(recorded_commands(html.read_text()))


def test_panda_recording_embeds_its_meshes(panda_recordings):
    full, without = panda_recordings
    commands = _commands(full)
    # One COLLADA mesh per link, the files' own text inlined (nothing fetched from elsewhere).
    assert commands.count(b"_meshfile_geometry") == len(PANDA_LINKS)
    assert commands.count(b"\xa6format\xa3dae") == len(PANDA_LINKS)  # msgpack: format = "dae"
    assert commands.count(b"<COLLADA") >= len(PANDA_LINKS)
    for link in PANDA_LINKS:
        assert f"/drake/visualizer/robot/panda_peg45/{link}/".encode() in commands, link
    assert b"set_animation" in commands
    parser = _ResourceRefs()
    parser.feed(full.read_text())
    assert not [ref for ref in parser.refs if EXTERNAL.match(ref[2])]
    assert b"_meshfile_geometry" not in _commands(without)


def test_panda_recording_is_compact_and_keeps_every_command(panda_recordings):
    full, _ = panda_recordings
    drake_page = (full.parent / "panda-drake.html").read_text()
    assert full.stat().st_size < 5_000_000, f"{full.stat().st_size} bytes"
    assert len(drake_page) > 3 * full.stat().st_size  # Drake's own page: about 15.5 MB
    ours, drakes = recorded_commands(full.read_text()), recorded_commands(drake_page)
    assert len(ours) == len(drakes) > 20
    collada = 0
    for mine, theirs in zip(ours, drakes, strict=True):  # the same commands, in the same order
        if b"<COLLADA" not in theirs:
            assert mine == theirs
            continue
        collada += 1
        a, b = msgpack.unpackb(mine), msgpack.unpackb(theirs)
        text_a, text_b = a["object"]["geometries"][0]["data"], b["object"]["geometries"][0]["data"]
        a["object"]["geometries"][0]["data"] = b["object"]["geometries"][0]["data"] = None
        assert a == b  # only the mesh text differs
        arrays_a, arrays_b = FLOAT_ARRAY.findall(text_a), FLOAT_ARRAY.findall(text_b)
        assert [x[0] for x in arrays_a] == [x[0] for x in arrays_b]
        for (name, va), (_, vb) in zip(arrays_a, arrays_b, strict=True):
            va, vb = np.array(va.split(), float), np.array(vb.split(), float)
            # 1e-4 m for the positions of these metre files, 1e-4 for normals: half of it at most
            assert va.shape == vb.shape and np.abs(va - vb).max() <= 0.5e-4 + 1e-12, name
        assert FLOAT_ARRAY.sub("", text_a) == FLOAT_ARRAY.sub("", text_b)
    assert collada == len(PANDA_LINKS)


def test_compact_collada_keeps_a_tenth_of_a_millimetre_in_the_files_unit():
    metres = '<unit meter="1"/><float_array id="m-positions-array">0.123456789 -0.00004 2</float_array>'
    assert compact_collada(metres).endswith(">0.1235 0 2</float_array>")
    millimetres = metres.replace('meter="1"', 'meter="0.001"')
    assert compact_collada(millimetres).endswith(">0.1 0 2</float_array>")
    normals = '<float_array id="m-normals-array">0.70710678 -0.70710678 0</float_array>'
    assert compact_collada(normals) == '<float_array id="m-normals-array">0.7071 -0.7071 0</float_array>'
    odd = '<float_array id="m-positions-array">1 two 3</float_array>'
    assert compact_collada(odd) == odd  # not a list of numbers: left as it is


def test_panda_recording_renders_its_meshes(panda_recordings, chromium, tmp_path):
    full, without = panda_recordings
    shot = screenshot(full, tmp_path / "panda.png", chromium=chromium, profile=tmp_path / "profile-panda")
    bare = screenshot(without, tmp_path / "bare.png", chromium=chromium, profile=tmp_path / "profile-bare")
    assert shot.shape == bare.shape == (768, 1024, 3)
    # What the meshes drew: ~3000 px here at the ready posture, an arm about 1 m tall.
    drawn = np.abs(shot.astype(int) - bare.astype(int)).max(axis=-1) > 30
    assert drawn.sum() > 1500, f"only {drawn.sum()} pixels change with the Panda's meshes: not drawn"
    # In the Panda's own colours: white and grey links (unsaturated, bright), not the scene's.
    _, saturation, value = hsv(shot)
    assert np.median(saturation[drawn]) < 40 and np.median(value[drawn]) > 120, (
        f"mesh pixels: median saturation {np.median(saturation[drawn]):.0f}, value {np.median(value[drawn]):.0f}"
    )
    # Both shots hold the same blue obstacle: the difference is the arm alone.
    assert abs(int(blue_mask(shot).sum()) - int(blue_mask(bare).sum())) < 0.5 * blue_mask(bare).sum()
