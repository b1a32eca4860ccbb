#!/usr/bin/env python3
"""Picture of the operator console for the docs (docs/images/operator_console.png).

Runs `collect_demos --device keyboard` in a pseudo-terminal, arms the dead-man (space),
holds Up (advance along the nasal floor) for a few seconds, quits with Esc, and renders the
last full console screen to a PNG (half-block pixels and text, DejaVu Sans Mono).

Needs: pyte and pillow (pip install pyte pillow), a release build of the example.
Usage: scripts/console_screenshot.py [SECONDS] [OUT.png]
"""
import os
import pty
import select
import sys
import tempfile
import time

import pyte
from PIL import Image, ImageDraw, ImageFont

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COLS, ROWS = 100, 40
CELL_W, CELL_H = 9, 18
FONT = "/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf"
NAMED = {
    "default": (220, 220, 220), "black": (0, 0, 0), "red": (205, 49, 49),
    "green": (13, 188, 121), "brown": (229, 229, 16), "yellow": (229, 229, 16),
    "blue": (36, 114, 200), "magenta": (188, 63, 188), "cyan": (17, 168, 205),
    "white": (229, 229, 229), "brightred": (241, 76, 76), "brightgreen": (35, 209, 139),
    "brightyellow": (245, 245, 67),
}


def colour(c, default):
    if c == "default":
        return default
    if isinstance(c, str) and len(c) == 6:
        try:
            return tuple(int(c[i:i + 2], 16) for i in (0, 2, 4))
        except ValueError:
            pass
    return NAMED.get(c, default)


def drive(seconds):
    binary = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")),
                          "release", "examples", "collect_demos")
    out_dir = tempfile.mkdtemp()
    pid, fd = pty.fork()
    if pid == 0:
        os.environ["TERM"] = "xterm-256color"
        os.environ["COLUMNS"], os.environ["LINES"] = str(COLS), str(ROWS)
        os.execv(binary, [binary, "--out", os.path.join(out_dir, "demos"),
                          "--device", "keyboard", "--episodes", "1", "--seed", "3"])
    raw = bytearray()

    def pump(t):
        end = time.time() + t
        while time.time() < end:
            r, _, _ = select.select([fd], [], [], 0.02)
            if r:
                try:
                    raw.extend(os.read(fd, 1 << 16))
                except OSError:
                    return

    pump(2.0)
    os.write(fd, b" ")
    t_end = time.time() + seconds
    while time.time() < t_end:
        os.write(fd, b"\x1b[A")
        pump(0.05)
    os.write(fd, b"\x1b")
    pump(1.0)
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
    # Each console screen starts with the cursor home; keep the last one drawn
    # while moving, and emulate the terminal on it alone (pyte is slow).
    screens = [s for s in bytes(raw).split(b"\x1b[1;1H") if b"moving" in s]
    if not screens:
        return None
    screen = pyte.Screen(COLS, ROWS)
    pyte.ByteStream(screen).feed(b"\x1b[1;1H" + screens[-1])
    return [[screen.buffer[y][x] for x in range(COLS)] for y in range(ROWS)]


def render(cells, path):
    font = ImageFont.truetype(FONT, 15)
    used = max((y for y in range(ROWS) if any(c.data.strip() for c in cells[y])), default=ROWS - 1) + 1
    img = Image.new("RGB", (COLS * CELL_W, used * CELL_H), (20, 20, 20))
    d = ImageDraw.Draw(img)
    for y in range(used):
        for x in range(COLS):
            c = cells[y][x]
            fg = colour(c.fg, (220, 220, 220))
            bg = colour(c.bg, (20, 20, 20))
            x0, y0 = x * CELL_W, y * CELL_H
            if c.data == "\u2580":
                d.rectangle([x0, y0, x0 + CELL_W - 1, y0 + CELL_H // 2 - 1], fill=fg)
                d.rectangle([x0, y0 + CELL_H // 2, x0 + CELL_W - 1, y0 + CELL_H - 1], fill=bg)
            elif c.data == "\u2588":
                d.rectangle([x0, y0 + 2, x0 + CELL_W - 1, y0 + CELL_H - 3], fill=fg)
            else:
                d.rectangle([x0, y0, x0 + CELL_W - 1, y0 + CELL_H - 1], fill=bg)
                if c.data.strip():
                    d.text((x0, y0 + 1), c.data, font=font, fill=fg)
    img.save(path, optimize=True)


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
    path = sys.argv[2] if len(sys.argv) > 2 else os.path.join(ROOT, "docs/images/operator_console.png")
    cells = drive(seconds)
    if cells is None:
        sys.exit("no console screen was captured")
    render(cells, path)
    print("wrote", path)


if __name__ == "__main__":
    main()
