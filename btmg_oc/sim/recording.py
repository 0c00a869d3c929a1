"""Meshcat recordings: a camera framed on the workspace, and compact self-contained HTML.

Drake's `Meshcat.StaticHtml()` writes one page holding Meshcat's JavaScript bundle (about
2.2 MB) and every scene command as an inline base64 msgpack blob; the meshes (COLLADA text
for the Panda, about 10 MB) travel inside their `set_object` commands, each once.
`compact_html` rewrites that page:

- vertex coordinates in COLLADA `float_array`s are written to 0.1 mm (positions, scaled by
  the file's `<unit meter=...>`) and 1e-4 (normals, texture coordinates): far below a pixel;
- every command and the JavaScript bundle are deflated; the browser inflates them with its
  own `DecompressionStream` (Chromium 80+, Firefox 113+, Safari 16.4+), so the page still
  loads nothing from elsewhere;
- the commands are applied in their recorded order once all are inflated.

A page that does not have the layout Drake 1.5x writes is returned unchanged (larger, and
still correct). `recorded_commands` reads the commands back out of either kind of page.

`workspace_camera` places the camera so that the robot at its start pose and the scene's
props and bodies fill the view (frame `world`, m).
"""

from __future__ import annotations

import base64
import json
import math
import re
import zlib
from collections.abc import Sequence

import numpy as np

from btmg_oc.logs import verbose

# Meshcat's default camera: three.js PerspectiveCamera with a 75 degree vertical field of view.
MESHCAT_FOV_DEG = 75.0
# From the target towards the camera: in front of the robot, to its right, above.
VIEW_DIRECTION = (1.0, -1.25, 0.8)
POSITION_RESOLUTION_M = 1e-4  # COLLADA vertex positions are written to this
UNITLESS_DECIMALS = 4  # normals and texture coordinates

_COMMAND = re.compile(
    r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)\s*'
    r"\.then\(res => res\.arrayBuffer\(\)\)\s*"
    r"\.then\(buffer => viewer\.handle_command_bytearray\(new Uint8Array\(buffer\)\)\);"
)
_BUNDLE = re.compile(r'<script type="text/javascript">(.*?)</script>', re.DOTALL)
_PAGE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)
_PACKED = re.compile(r"var btmgCommands = (\[.*?\]);\n", re.DOTALL)
_FLOAT_ARRAY = re.compile(r'(<float_array\b[^>]*\bid="([^"]*)"[^>]*>)([^<]*)(</float_array>)')
_UNIT = re.compile(r'<unit\b[^>]*\bmeter="([^"]+)"')

_INFLATE_JS = """function btmgInflate(b64) {
  return fetch("data:application/octet-binary;base64," + b64)
    .then(res => new Response(res.body.pipeThrough(new DecompressionStream("deflate"))).arrayBuffer());
}"""


def recording_meshcat():
    """A Meshcat for writing recordings: its server's "listening for connections" line, which
    means nothing to a user who only writes a file, is not logged (Drake's other messages are)."""
    import logging

    from pydrake.geometry import Meshcat

    logger = logging.getLogger("drake")
    level = logger.level
    if not verbose():  # `btmg-oc -v` shows it
        logger.setLevel(logging.WARNING)
    try:
        return Meshcat()
    finally:
        logger.setLevel(level)


def workspace_camera(
    points: np.ndarray,
    fov_deg: float = MESHCAT_FOV_DEG,
    direction: Sequence[float] = VIEW_DIRECTION,
    margin: float = 0.15,
) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, target), m in `world`, that frame `points` (n x 3, m, `world`).

    The target is the centre of the points' bounding box; the camera looks at it along
    -`direction` from the distance at which the box's circumscribed sphere, grown by
    `margin` m (the arm moves beyond its start pose), fills the vertical field of view.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    low, high = pts.min(axis=0), pts.max(axis=0)
    target = 0.5 * (low + high)
    radius = float(np.linalg.norm(0.5 * (high - low))) + margin
    distance = radius / math.sin(math.radians(fov_deg) / 2.0)
    d = np.asarray(direction, dtype=float)
    return target + distance * d / np.linalg.norm(d), target


def bounding_radius(shape) -> float:
    """The radius (m) of a sphere about the shape's frame origin that holds the shape
    (`btmg_oc.sim.scene` shapes)."""
    from btmg_oc.sim.scene import Box, Cylinder, Prism, Sphere

    if isinstance(shape, Box):
        return 0.5 * float(np.linalg.norm(shape.size))
    if isinstance(shape, Cylinder):
        return math.hypot(shape.radius, 0.5 * shape.length)
    if isinstance(shape, Sphere):
        return float(shape.radius)
    if isinstance(shape, Prism):
        return math.hypot(max(math.hypot(x, y) for x, y in shape.polygon), 0.5 * shape.height)
    raise TypeError(f"shape: expected a Box, Cylinder, Sphere or Prism, got {type(shape).__name__}")


def _short_number(value: str, decimals: int) -> str:
    text = f"{float(value):.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def compact_collada(text: str) -> str:
    """COLLADA text with its float arrays written to 0.1 mm (positions, in the file's unit)
    and 1e-4 (other arrays); everything else unchanged."""
    unit = _UNIT.search(text)
    try:
        meter = float(unit.group(1)) if unit else 1.0
    except ValueError:
        meter = 1.0
    if not (math.isfinite(meter) and meter > 0):
        meter = 1.0
    position_decimals = max(0, math.ceil(-math.log10(POSITION_RESOLUTION_M / meter) - 1e-9))

    def shorten(match: re.Match) -> str:
        decimals = position_decimals if "position" in match.group(2).lower() else UNITLESS_DECIMALS
        try:
            numbers = " ".join(_short_number(v, decimals) for v in match.group(3).split())
        except ValueError:  # not a plain list of numbers: leave it as it is
            return match.group(0)
        return match.group(1) + numbers + match.group(4)

    return _FLOAT_ARRAY.sub(shorten, text)


def _compact_command(blob: bytes) -> bytes:
    """A msgpack command with its COLLADA meshes shortened (other commands unchanged)."""
    if b"\xa3dae" not in blob:  # msgpack of the string "dae": no COLLADA mesh inside
        return blob
    import msgpack

    command = msgpack.unpackb(blob, raw=False, strict_map_key=False)
    geometries = (command.get("object") or {}).get("geometries") or () if isinstance(command, dict) else ()
    changed = False
    for geometry in geometries:
        if isinstance(geometry, dict) and geometry.get("format") == "dae" and isinstance(geometry.get("data"), str):
            geometry["data"] = compact_collada(geometry["data"])
            changed = True
    return msgpack.packb(command, use_bin_type=True) if changed else blob


def _deflated(data: bytes) -> str:
    return base64.b64encode(zlib.compress(data, 9)).decode("ascii")


def compact_html(html: str) -> str:
    """A Meshcat `StaticHtml()` page made smaller (see the module docstring); the same page
    if it is not laid out as Drake writes it."""
    bundle, page = _BUNDLE.search(html), None
    if bundle is not None:
        page = _PAGE_SCRIPT.search(html, bundle.end())
    if bundle is None or page is None or not _COMMAND.search(page.group(1)):
        return html
    script = page.group(1)
    blobs = [_compact_command(base64.b64decode(m.group(1))) for m in _COMMAND.finditer(script)]
    setup = _COMMAND.sub("", script)
    packed = json.dumps([_deflated(b) for b in blobs], separators=(",", ":"))
    new_script = (
        f"{_INFLATE_JS}\nbtmgInflate({json.dumps(_deflated(bundle.group(1).encode()))})\n"
        "  .then(code => { (0, eval)(new TextDecoder().decode(code)); })\n"
        "  .then(() => {\n"
        f"{setup}\n"
        f"var btmgCommands = {packed};\n"
        "Promise.all(btmgCommands.map(btmgInflate)).then(buffers => buffers.forEach(\n"
        "  buffer => viewer.handle_command_bytearray(new Uint8Array(buffer))));\n"
        "  });\n"
    )
    return html[: bundle.start()] + f"<script>{new_script}</script>" + html[page.end() :]


def recorded_commands(html: str) -> list[bytes]:
    """The msgpack scene commands of a recording, in order: from a `compact_html` page
    (inflated) or from Drake's own page."""
    packed = _PACKED.search(html)
    if packed is not None:
        return [zlib.decompress(base64.b64decode(b)) for b in json.loads(packed.group(1))]
    return [base64.b64decode(m.group(1)) for m in _COMMAND.finditer(html)]
