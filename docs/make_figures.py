"""Regenerate the README's picture: ``python docs/make_figures.py`` (needs the demo's output).

Runs ``sphererobot demo --out demo`` if ``demo/mpc/mpc.json`` is missing, animates the closed
loop and keeps a late frame as ``docs/robot.png``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

from sphererobot.animation import animate

HERE = Path(__file__).resolve().parent


def main() -> None:
    result = Path("demo/mpc/mpc.json")
    if not result.exists():
        subprocess.run([sys.executable, "-c", "from ocp.cli import main; main()", "demo",
                        "--out", "demo"], check=True)
    with tempfile.TemporaryDirectory() as tmp:
        gif = Path(tmp, "robot.gif")
        animate(result, gif, fps=10, max_frames=40, view="fixed", dpi=130)
        with Image.open(gif) as im:
            im.seek(im.n_frames - 1)
            im.convert("RGB").save(HERE / "robot.png")
    print(f"wrote {HERE / 'robot.png'}")


if __name__ == "__main__":
    main()
