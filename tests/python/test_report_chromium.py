"""Interop test of `excavlog report` (issue 5, item 3) in headless Chromium (Debian's
`chromium`): the self-contained page loads with no console errors and no blocked
requests, every figure decodes, and no figure is blank (pixel variance, decoded with the
standard library's zlib).

Needs: apt-get install chromium; pip install pytest
"""

import base64
import os
import re
import shutil
import struct
import subprocess
import tempfile
import zlib
from pathlib import Path

import pytest

from analysis_helpers import run, sim

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
    "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000",
]


def decode_png(data: bytes):
    """(width, height, rows of RGB bytes) of an 8-bit RGB/RGBA PNG, stdlib only."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, color = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and color in (2, 6), (depth, color)
            bpp = 3 if color == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line) if bpp == 3 else bytes(x for j, x in enumerate(line) if j % 4 != 3))
        prev = line
    return w, h, rows


def blankness(png: bytes):
    """(variance of the grey level, fraction of non-white pixels)."""
    w, h, rows = decode_png(png)
    grey = [sum(r[i:i + 3]) / 3 for r in rows[::2] for i in range(0, len(r), 6)]
    mean = sum(grey) / len(grey)
    var = sum((g - mean) ** 2 for g in grey) / len(grey)
    ink = sum(1 for g in grey if g < 250) / len(grey)
    return var, ink


def chromium(url: str, *extra):
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *extra, url],
            capture_output=True, text=True, timeout=120,
        )


def console_errors(stderr: str):
    return [l for l in stderr.splitlines()
            if "CONSOLE" in l or "Uncaught" in l or "Refused to" in l or "net::ERR" in l]


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    logs = [sim(d / "ext-td300.mcap", td_hat=0.3), sim(d / "ext-td150.mcap", td_hat=0.15)]
    out = d / "report"
    r = run("report", *logs, "--out", out)
    assert (out / "index.html").exists(), r.stderr
    return out


def test_figures_are_not_blank(report_dir):
    pngs = sorted(report_dir.glob("*.png"))
    names = {p.name for p in pngs}
    # Runs are named for people by their file (the dataset's content run id is a column).
    assert names == {"overlay.png", "predictor.png", "run-ext-td300.png", "run-ext-td150.png"}, names
    html = (report_dir / "index.html").read_text()
    inlined = [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([^"]+)"', html)]
    assert sorted(inlined) == sorted(p.read_bytes() for p in pngs), "the page inlines the same figures"
    for p in pngs:
        var, ink = blankness(p.read_bytes())
        assert var > 100 and ink > 0.01, (p.name, var, ink)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
def test_page_loads_in_headless_chromium_without_errors(report_dir):
    index = report_dir / "index.html"
    html = index.read_text()
    assert "http://" not in html and "https://" not in html
    r = chromium(index.as_uri(), "--dump-dom")
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body, r.stdout[:500] + r.stderr[-2000:]
    assert 'data-status="loaded"' in body.group(0), body.group(0)
    n = html.count("<img ")
    assert f'data-images="{n}/{n}"' in body.group(0), body.group(0)
    assert re.search(r'<pre id="page-errors"[^>]*></pre>', r.stdout), "errors recorded by the page"
    assert console_errors(r.stderr) == []
    # A screenshot of the rendered page is not blank either.
    shot = report_dir / "screenshot.png"
    r = chromium(index.as_uri(), f"--screenshot={shot}", "--window-size=1300,1800", "--hide-scrollbars")
    assert shot.exists(), r.stderr[-2000:]
    var, ink = blankness(shot.read_bytes())
    assert var > 100 and ink > 0.02, (var, ink)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
def test_the_checks_do_catch_a_broken_page(tmp_path, report_dir):
    bad = tmp_path / "bad.html"
    html = (report_dir / "index.html").read_text()
    bad.write_text(html.replace("</body>", "<script>no_such_function();</script></body>"))
    r = chromium(bad.as_uri(), "--dump-dom")
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body and 'data-status="errors"' in body.group(0), body
    assert console_errors(r.stderr), "chromium reports the console error"


# Reports of 1, 5 and 12 runs (issue 13, item 10): every figure decodes at its size, the
# page's legend shows every run in a style of its own, the predictor figure has a panel
# per run, and the overlay's legend (below its panels) draws every run's colour.

TD_HATS = [0.15 + 0.025 * i for i in range(12)]


@pytest.fixture(scope="module")
def many_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("many")
    return [sim(d / f"run-{i:02d}.mcap", td_hat=td) for i, td in enumerate(TD_HATS)]


def run_colors():
    """The 12 run colours of analysis/src/plot.rs (COLORS)."""
    src = (Path(__file__).resolve().parents[2] / "analysis" / "src" / "plot.rs").read_text()
    block = src[src.index("pub const COLORS"):]
    block = block[:block.index("];")]
    return [tuple(map(int, m)) for m in re.findall(r"RGBColor\((\d+), (\d+), (\d+)\)", block)]


def png_size(data: bytes):
    return struct.unpack(">II", data[16:24])


@pytest.mark.parametrize("n", [1, 5, 12])
def test_figures_keep_every_run(tmp_path, many_logs, n):
    out = tmp_path / "report"
    r = run("report", *many_logs[:n], "--out", out)
    assert (out / "index.html").exists(), r.stderr
    pred = (out / "predictor.png").read_bytes()
    assert png_size(pred) == (1200, 300 * ((n + 3) // 4)), "a predictor panel per run"
    html = (out / "index.html").read_text()
    assert "predictor-left-out" not in html
    assert "<th>t_sliding</th>" in html
    fig = out / ("overlay.png" if n > 1 else next(p.name for p in out.glob("run-*.png")))
    w, h, rows = decode_png(fig.read_bytes())
    assert h > 900, "the legend is below the 900 px of panels"
    legend = {tuple(r[i:i + 3]) for r in rows[900:] for i in range(0, len(r), 3)}
    for i, c in enumerate(run_colors()[:n]):
        assert c in legend, f"run {i}'s colour {c} in the legend"


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
@pytest.mark.parametrize("n", [1, 5, 12])
def test_page_of_n_runs_renders_in_chromium(tmp_path, many_logs, n):
    out = tmp_path / "report"
    run("report", *many_logs[:n], "--out", out)
    index = out / "index.html"
    r = chromium(index.as_uri(), "--dump-dom")
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body, r.stdout[:500] + r.stderr[-2000:]
    tag = body.group(0)
    assert 'data-status="loaded"' in tag, tag
    imgs = 1 + n + (1 if n > 1 else 0)  # predictor, each run, the overlay
    assert f'data-images="{imgs}/{imgs}"' in tag, tag
    sizes = re.search(r'data-image-sizes="([^"]*)"', tag).group(1).split()
    assert len(sizes) == imgs and all(int(s.split("x")[0]) > 0 and int(s.split("x")[1]) > 0 for s in sizes), sizes
    assert f"1200x{300 * ((n + 3) // 4)}" in sizes, ("predictor.png with a panel per run", sizes)
    # n swatches, all rendered, n distinct colour/dash styles.
    assert f'data-legend="{n}/{n}/{n}"' in tag, tag
    assert console_errors(r.stderr) == []
    shot = tmp_path / f"screenshot-{n}.png"
    r = chromium(index.as_uri(), f"--screenshot={shot}", "--window-size=1300,2400", "--hide-scrollbars")
    assert shot.exists(), r.stderr[-2000:]
    var, ink = blankness(shot.read_bytes())
    assert var > 100 and ink > 0.02, (var, ink)
