"""A picture of a recording as Rerun's own viewer draws it with its layout: ``rerun FILE --screenshot-to``,
on the machine's display or, where it has none, on an Xvfb server of its own with Mesa's software Vulkan
renderer (Debian's ``xvfb`` and ``mesa-vulkan-drivers``). ``absim view DIR --screenshot OUT.png`` uses it.

The viewer draws 10 frames and then the picture, at twice the window's size in points (``--window-size``),
so a 1280 x 800 window makes a 2560 x 1600 picture. Xvfb's screen is made wider than twice that window, so
that its pointer, which starts in the middle of the screen, hovers over nothing in the picture; the viewer's
log (which it also shows as notifications over the views) is turned down to errors."""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from dbc.base.errors import ViewerError
from tools.run.recording import rerun_cli

XVFB_PACKAGE = "xvfb"
VULKAN_PACKAGE = "mesa-vulkan-drivers"


@dataclass(frozen=True)
class Window:
    """The viewer's window [logical points]; the picture has twice as many pixels each way."""

    width: int = 1280
    height: int = 800


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def vulkan_drivers() -> list[Path]:
    """The Vulkan drivers' manifests the Vulkan loader finds (its environment variables, then its folders)."""
    listed = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
    if listed:
        return [Path(p) for p in listed.split(os.pathsep) if Path(p).is_file()]
    data = os.environ.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share"
    folders = [Path(d) / "vulkan" / "icd.d" for d in data.split(":") if d] + [Path("/etc/vulkan/icd.d")]
    return sorted(p for d in folders if d.is_dir() for p in d.glob("*.json"))


def unavailable() -> str | None:
    """Why this machine cannot render a picture, naming the Debian package it lacks; None where it can."""
    if has_display():
        return None  # the viewer renders with the display's own driver
    if shutil.which("Xvfb") is None:
        return f"no display and no Xvfb to draw on: install Debian's {XVFB_PACKAGE} (apt-get install {XVFB_PACKAGE})"
    if not vulkan_drivers():
        return (
            f"no Vulkan driver for the viewer to render with: install Debian's {VULKAN_PACKAGE} (Mesa's "
            f"software renderer; apt-get install {VULKAN_PACKAGE})"
        )
    return None


def screenshot(
    rrd: Path, out: Path, blueprint: Path | None = None, window: Window = Window(), timeout_s: float = 300.0
) -> None:
    """Render ``rrd`` (with the layout in ``blueprint``, an .rbl, in place of the file's own) into the PNG
    ``out``, written whole or not at all. ViewerError where the machine cannot render or the viewer fails."""
    why = unavailable()
    if why:
        raise ViewerError(why)
    if out.suffix.lower() != ".png":
        raise ViewerError(f"{out}: the picture is written as PNG: name it .png")
    part = out.with_name(f".{out.stem}.partial.png")
    with tempfile.TemporaryDirectory(prefix="absim-view-") as tmp:
        env = {**os.environ, "RUST_LOG": "error", "XDG_RUNTIME_DIR": os.environ.get("XDG_RUNTIME_DIR") or tmp}
        xvfb = None
        try:
            if not has_display():
                xvfb, env["DISPLAY"] = _start_xvfb(window)
            cmd = [
                *rerun_cli(),
                "--new",
                "--bind",
                "127.0.0.1",
                "--window-size",
                f"{window.width}x{window.height}",
                "--screenshot-to",
                str(part),
                str(rrd),
                *([str(blueprint)] if blueprint else []),
            ]
            try:
                res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise ViewerError(
                    f"the Rerun viewer did not finish the picture of {rrd} in {timeout_s:.0f} s"
                ) from None
            if res.returncode != 0 or not part.is_file():
                lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
                raise ViewerError(
                    f"the Rerun viewer could not render {rrd}: "
                    f"{lines[-1] if lines else f'exit {res.returncode}, no picture'}"
                )
            os.replace(part, out)
        finally:
            part.unlink(missing_ok=True)
            if xvfb is not None:
                xvfb.terminate()
                try:
                    xvfb.wait(5)
                except subprocess.TimeoutExpired:
                    xvfb.kill()
                    xvfb.wait()


def _start_xvfb(window: Window) -> tuple[subprocess.Popen, str]:
    """An Xvfb server on a free display (``-displayfd``), local clients only; returns it and its DISPLAY."""
    # wider than the picture: its pointer starts at the screen's middle, right of the window
    screen = f"{4 * window.width + 64}x{2 * window.height + 64}x24"
    r, w = os.pipe()
    try:
        proc = subprocess.Popen(
            ["Xvfb", "-displayfd", str(w), "-screen", "0", screen, "-nolisten", "tcp"],
            pass_fds=(w,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
    finally:
        os.close(w)
    try:
        number = b""
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([r], [], [], 10.0)
            chunk = os.read(r, 16) if ready else b""
            if not chunk:
                proc.kill()
                err = proc.communicate()[1].decode(errors="replace").strip().splitlines()
                raise ViewerError(f"Xvfb did not start{': ' + err[-1] if err else ''}")
            number += chunk
    finally:
        os.close(r)
    return proc, f":{int(number)}"
