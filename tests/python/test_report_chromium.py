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
    assert {p.name for p in pngs} == {"overlay.png", "predictor.png", "run-ext-td300.png", "run-ext-td150.png"}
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
