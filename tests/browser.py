"""Headless Chromium (Debian's) driven by Playwright, for checking what the Rerun web viewer
draws. The viewer renders everything on a canvas, so checks use its console messages and the
pixels of the colours the dashboard uses.

It is also the command docs/dashboard.md gives for looking at a dashboard without a display:

    .venv/bin/python tests/browser.py http://127.0.0.1:9090/ --out viewer.png

waits until the viewer has started and draws the colours of the dashboard's first robot and of
the security circles
(`--colour R,G,B`, repeatable, to wait for others), then writes the screenshot; exit 1 if they
do not show within `--timeout` seconds (the last screenshot is written all the same)."""

from __future__ import annotations

import argparse
import io
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


DRAWN_COLOURS = {"robot": (31, 119, 180), "security circle": (250, 140, 60)}
"""The dashboard's first robot and the obstacles' security circles (orchestrator/outputs/
scene.py: a test holds them equal), which the formation view shows once the run is drawn."""


def colour_pixels(png: bytes, rgb: tuple[int, int, int], tolerance: int = 30) -> int:
    from PIL import Image
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(image - np.array(rgb)).max(axis=-1) <= tolerance).sum())


@dataclass
class ViewerCheck:
    console: list[str] = field(default_factory=list)
    pixels: dict[str, int] = field(default_factory=dict)
    screenshot: bytes = b""
    seconds: float = 0.0


def check_viewer(url: str, colours: dict[str, tuple[int, int, int]], min_pixels: int,
                 timeout: float = 120.0, screenshot_path: str | None = None,
                 until: "Callable[[bytes], bool] | None" = None) -> ViewerCheck:
    """Open the viewer and wait until every named colour covers at least `min_pixels` (and
    `until(screenshot)` holds, if given)."""
    from playwright.sync_api import sync_playwright
    result = ViewerCheck()
    started = time.monotonic()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 640})
            page.on("console", lambda msg: result.console.append(msg.text))
            page.goto(url, wait_until="load", timeout=60_000)
            while time.monotonic() - started < timeout:
                if any("Rerun has crashed" in line for line in result.console):
                    break
                page.wait_for_timeout(2000)
                if not any("App started" in line for line in result.console):
                    continue
                result.screenshot = page.screenshot(timeout=90_000)   # swiftshader under load is slow
                result.pixels = {name: colour_pixels(result.screenshot, rgb)
                                 for name, rgb in colours.items()}
                if all(v >= min_pixels for v in result.pixels.values()) and (
                        until is None or until(result.screenshot)):
                    break
        finally:
            browser.close()
    if screenshot_path and result.screenshot:
        with open(screenshot_path, "wb") as f:
            f.write(result.screenshot)
    result.seconds = time.monotonic() - started
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tests/browser.py", description="Screenshot a Rerun web viewer in headless "
        "Chromium, once it draws the given colours.")
    parser.add_argument("url")
    parser.add_argument("--out", required=True, metavar="PNG")
    parser.add_argument("--colour", action="append", default=[], metavar="R,G,B")
    parser.add_argument("--min-pixels", type=int, default=100, metavar="N")
    parser.add_argument("--timeout", type=float, default=120.0, metavar="S")
    args = parser.parse_args(argv)
    colours = {c: tuple(int(v) for v in c.split(",")) for c in args.colour} or DRAWN_COLOURS
    result = check_viewer(args.url, colours, args.min_pixels, args.timeout, args.out)
    drawn = bool(result.pixels) and all(v >= args.min_pixels for v in result.pixels.values())
    said = ", ".join(f"{name} {count} px" for name, count in result.pixels.items())
    if not result.screenshot:
        print(f"not drawn after {result.seconds:.1f} s: the viewer did not start")
    else:
        print(f"{'drawn' if drawn else 'not drawn'} after {result.seconds:.1f} s ({said}); "
              f"wrote {args.out}")
    return 0 if drawn else 1


if __name__ == "__main__":
    sys.exit(main())
