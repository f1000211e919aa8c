"""End-to-end test of `wallbounce run`: the files it writes and what its Meshcat recording shows.

A 0.5 s scenario (one wall at x = 0.55) is run once through the command line entry point. The
recording.html it writes is then rendered by headless Chromium (software WebGL through SwiftShader)
and the screenshot is checked for the robot's orange body. A blank page rendered the same way is the
negative control: it must fail both image checks, so the checks can fail at all.

Chromium is required, not optional: CI installs it, so a missing browser fails the test loudly.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from wallbounce.cli import main

SCENARIO_YAML = """\
name: recording_test
description: Standing 0.5 m from a wall, no push; a short run to record.
duration: 0.5
walls:
  - name: front_wall
    start: [0.55, -1.5]
    end: [0.55, 1.5]
    thickness: 0.1
    height: 2.0
initial:
  position: [0.0, 0.0]
"""

SCREENSHOT_TIMEOUT = 60.0  # s, per Chromium run (one usually takes 3-10 s)
SCREENSHOT_ATTEMPTS = 2  # a run that hangs is tried once more (see screenshot)
MIN_ORANGE_PIXELS = 500  # of 800 x 600; the robot's body covers ~1500-2000 in the default camera view
MIN_PIXEL_STD = 10.0


# --- helpers -------------------------------------------------------------------------------------

def _chromium() -> str:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    pytest.fail("headless Chromium is required for the recording tests but was not found at "
                "/usr/bin/chromium or on the PATH; install it (Debian: `apt-get install chromium`)",
                pytrace=False)


def screenshot(html: Path, png: Path, user_data_dir: Path) -> Path:
    """Renders file://`html` in headless Chromium into `png` (800 x 600) and returns `png`.

    Headless Chromium with a virtual-time budget now and then never exits (seen about once in a few
    dozen suite runs on a loaded host, with nothing in its output), so a run that times out is killed
    and tried once more with a fresh profile; a second timeout, or any failed exit, fails the test."""
    for attempt in range(1, SCREENSHOT_ATTEMPTS + 1):
        output = _chromium_screenshot(html, png, user_data_dir / f"attempt-{attempt}")
        if output is not None:
            return png
    pytest.fail(f"Chromium did not finish a screenshot of {html} within {SCREENSHOT_TIMEOUT:.0f} s in "
                f"{SCREENSHOT_ATTEMPTS} attempts")


def _chromium_screenshot(html: Path, png: Path, user_data_dir: Path) -> bytes | None:
    """One headless Chromium run writing `png`: its output, or None when it timed out (then killed)."""
    user_data_dir.mkdir(parents=True, exist_ok=False)  # a fresh profile for every run
    command = [
        _chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={user_data_dir}", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
        "--virtual-time-budget=8000", "--window-size=800,600", f"--screenshot={png}",
        html.resolve().as_uri(),
    ]
    # Own process group, so a timeout can end Chromium's renderer and GPU processes too.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True)
    try:
        output, _ = process.communicate(timeout=SCREENSHOT_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        output, _ = process.communicate()
        print(f"Chromium timed out on {html}; its output ended:\n{_tail(output)}")
        return None
    if process.returncode != 0 or not png.is_file() or png.stat().st_size == 0:
        pytest.fail(f"Chromium exited with {process.returncode} and "
                    f"{'wrote an empty' if png.is_file() else 'did not write the'} screenshot {png}; "
                    f"its output ended:\n{_tail(output)}")
    return output


def _tail(output: bytes, lines: int = 20) -> str:
    return "\n".join(output.decode(errors="replace").splitlines()[-lines:])


def decode_png(data: bytes) -> np.ndarray:
    """A minimal PNG decoder: 8-bit grey/RGB/grey+alpha/RGBA, not interlaced -> uint8 (H, W, C)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    width, height, depth, color_type, _, _, interlace = header
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(color_type)
    if depth != 8 or channels is None or interlace:
        raise ValueError(f"unsupported PNG (bit depth {depth}, colour type {color_type}, interlace {interlace})")
    raw = zlib.decompress(b"".join(idat))
    stride = width * channels
    out = np.zeros((height, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        start = y * (stride + 1)
        kind = raw[start]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=start + 1).astype(np.int32)
        if kind == 0:
            cur = line
        elif kind == 2:
            cur = (line + prev) & 0xFF
        else:  # Sub, Average and Paeth depend on the pixel to the left: go byte by byte
            cur = np.zeros(stride, dtype=np.int32)
            for x in range(stride):
                a = cur[x - channels] if x >= channels else 0
                b = prev[x]
                c = prev[x - channels] if x >= channels else 0
                if kind == 1:
                    predictor = a
                elif kind == 3:
                    predictor = (a + b) // 2
                elif kind == 4:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    predictor = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                else:
                    raise ValueError(f"bad PNG filter type {kind} in row {y}")
                cur[x] = (line[x] + predictor) & 0xFF
        out[y] = cur
        prev = cur
    return out.astype(np.uint8).reshape(height, width, channels)


def load_rgb(png: Path) -> np.ndarray:
    """The image as uint8 (H, W, 3): through Pillow if importable, else matplotlib, else decode_png."""
    try:
        from PIL import Image
    except ImportError:
        pass
    else:
        with Image.open(png) as image:
            return np.asarray(image.convert("RGB"), dtype=np.uint8)
    try:
        import matplotlib.image
    except ImportError:
        pixels = decode_png(png.read_bytes())
    else:
        pixels = matplotlib.image.imread(png)  # float in [0, 1] for PNGs
        pixels = np.round(np.asarray(pixels) * 255).astype(np.uint8)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.shape[2] in (1, 2):  # grey (+ alpha)
        pixels = np.repeat(pixels[..., :1], 3, axis=2)
    return pixels[..., :3]


def orange_pixels(rgb: np.ndarray) -> int:
    """Pixels near the robot body's orange (rgba 0.95 0.45 0.1, i.e. ~ 242 115 25), lit or shaded."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 200) & (g > 70) & (g < 150) & (b < 70)))


# --- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """Runs the short wall scenario through the command line; returns its output directory."""
    root = tmp_path_factory.mktemp("recording")
    scenario = root / "wall.yaml"
    scenario.write_text(SCENARIO_YAML)
    output = root / "run"
    code = main(["run", str(scenario), "--output", str(output)])
    assert code == 0, f"`wallbounce run {scenario}` exited with {code}"
    summary = json.loads((output / "summary.json").read_text())
    for key in ("final_position", "max_lean_deg", "max_contact_force"):
        assert key in summary, f"summary.json lacks {key!r}: {sorted(summary)}"
    assert (output / "diagram.dot").is_file()
    return output


@pytest.fixture(scope="module")
def recording_screenshot(run_dir, tmp_path_factory) -> tuple[Path, np.ndarray]:
    """Chromium's screenshot of recording.html: the PNG file and its pixels (H, W, 3)."""
    root = tmp_path_factory.mktemp("screenshot")
    png = screenshot(run_dir / "recording.html", root / "recording.png", root / "profile")
    return png, load_rgb(png)


# --- tests ---------------------------------------------------------------------------------------

def test_run_writes_summary_and_diagram(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(summary["final_position"]) == 2
    assert np.isfinite(summary["max_lean_deg"]) and np.isfinite(summary["max_contact_force"])
    assert (run_dir / "diagram.dot").read_text().lstrip().startswith("digraph")


REMOTE_SCRIPT = re.compile(r"""<script\b[^>]*\bsrc\s*=\s*["']?\s*(?:https?:)?//""", re.IGNORECASE)
REMOTE_STYLESHEET = re.compile(r"""<link\b[^>]*\bhref\s*=\s*["']?\s*(?:https?:)?//""", re.IGNORECASE)


def test_recording_html_is_self_contained(run_dir):
    html = run_dir / "recording.html"
    assert html.is_file(), f"{html} was not written"
    text = html.read_text(errors="replace")
    assert "<html" in text.lower()
    assert html.stat().st_size > 100_000, f"{html} is only {html.stat().st_size} bytes: no embedded viewer?"
    remote = REMOTE_SCRIPT.findall(text) + REMOTE_STYLESHEET.findall(text)
    assert not remote, f"{html} loads from remote hosts: {remote}"


def test_self_contained_check_can_fail():
    assert REMOTE_SCRIPT.search('<script type="module" src="https://cdn.example.com/meshcat.js">')
    assert REMOTE_SCRIPT.search("<script src=//cdn.example.com/x.js></script>")
    assert not REMOTE_SCRIPT.search('<script>const s = "https://example.com";</script>')


def test_recording_renders_the_robot(recording_screenshot):
    _, rgb = recording_screenshot
    assert rgb.shape == (600, 800, 3), rgb.shape
    std = float(rgb.std())
    assert std > MIN_PIXEL_STD, f"the screenshot is (nearly) blank: pixel std {std:.1f}"
    count = orange_pixels(rgb)
    assert count >= MIN_ORANGE_PIXELS, (
        f"only {count} orange (robot body) pixels in the screenshot, expected >= {MIN_ORANGE_PIXELS}")


def test_blank_page_fails_the_image_checks(tmp_path):
    """Negative control: the same pipeline on a blank page must find neither the robot nor contrast."""
    page = tmp_path / "blank.html"
    page.write_text("<!DOCTYPE html><html><head><title>blank</title></head><body></body></html>\n")
    rgb = load_rgb(screenshot(page, tmp_path / "blank.png", tmp_path / "profile"))
    assert orange_pixels(rgb) < MIN_ORANGE_PIXELS // 10, orange_pixels(rgb)
    assert float(rgb.std()) <= MIN_PIXEL_STD, float(rgb.std())


def test_fallback_png_decoder_matches_pillow(recording_screenshot):
    """decode_png (used when neither Pillow nor matplotlib is importable) on Chromium's own PNG."""
    Image = pytest.importorskip("PIL.Image")
    png, rgb = recording_screenshot
    with Image.open(png) as image:
        reference = np.asarray(image)
    decoded = decode_png(png.read_bytes())
    assert decoded.shape[:2] == reference.shape[:2]
    np.testing.assert_array_equal(decoded.reshape(reference.shape), reference)


def _encode_png(pixels: np.ndarray) -> bytes:
    """An RGB PNG whose rows cycle through filter types 0-4 (None, Sub, Up, Average, Paeth)."""
    height, width, channels = pixels.shape
    rows, prev = [], np.zeros(width * channels, dtype=np.int32)
    for y in range(height):
        line = pixels[y].reshape(-1).astype(np.int32)
        left = np.concatenate([np.zeros(channels, np.int32), line[:-channels]])
        upleft = np.concatenate([np.zeros(channels, np.int32), prev[:-channels]])
        kind = y % 5
        if kind == 0:
            predictor = np.zeros_like(line)
        elif kind == 1:
            predictor = left
        elif kind == 2:
            predictor = prev
        elif kind == 3:
            predictor = (left + prev) // 2
        else:
            p = left + prev - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - prev), np.abs(p - upleft)
            predictor = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
        rows.append(bytes([kind]) + ((line - predictor) & 0xFF).astype(np.uint8).tobytes())
        prev = line

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b""))


def test_fallback_png_decoder_all_filter_types():
    pixels = np.random.default_rng(0).integers(0, 256, size=(10, 7, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_png(_encode_png(pixels)), pixels)
