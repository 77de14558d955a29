"""The Franka Panda both backends load: pybullet_data's URDF, in a light and a full variant.

- ``full``: the stock visual meshes.
- ``light`` (default): each link's collision mesh doubles as its visual, with one flat colour per
  link. Rendering the robot is what costs on a CPU (TinyRenderer 64x64: ~25 ms a frame with the
  stock meshes, ~2.6 ms with these), and the silhouette and per-link colours are the same.

Both variants are written once into a cache folder (``$REPLAN_BENCH_CACHE`` or
``~/.cache/replan-bench``) with absolute mesh paths. One quirk is fixed on the way: the collision
mesh of link 6 names an ``.mtl`` file that points at a Windows texture path, which SAPIEN's loader
rejects (PyBullet ignores it), so the copies of the collision meshes drop their ``mtllib`` lines.
Nothing is downloaded: the meshes come from the installed ``pybullet_data`` package.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pybullet_data

# One flat colour per link in the light variant, close to the stock Panda's look.
PANDA_WHITE = (0.92, 0.92, 0.92, 1.0)
PANDA_DARK = (0.25, 0.25, 0.27, 1.0)
LIGHT_LINK_COLOURS = {
    "panda_link0": PANDA_WHITE,
    "panda_link1": PANDA_WHITE,
    "panda_link2": PANDA_WHITE,
    "panda_link3": PANDA_WHITE,
    "panda_link4": PANDA_WHITE,
    "panda_link5": PANDA_WHITE,
    "panda_link6": PANDA_WHITE,
    "panda_link7": PANDA_DARK,
    "panda_hand": PANDA_WHITE,
    "panda_leftfinger": PANDA_DARK,
    "panda_rightfinger": PANDA_DARK,
}
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]
EE_LINK = "panda_grasptarget"
BASE_LINK = "panda_link0"
FINGER_OPEN_M = 0.04


def _source_dir() -> Path:
    return Path(pybullet_data.getDataPath()) / "franka_panda"


def cache_dir() -> Path:
    return Path(os.environ.get("REPLAN_BENCH_CACHE", Path.home() / ".cache" / "replan-bench"))


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _strip_mtllib(src: Path, dst: Path) -> None:
    text = src.read_text()
    _atomic_write(dst, re.sub(r"^(mtllib|usemtl)\b.*$", "", text, flags=re.MULTILINE))


def _build(variant: str, out: Path) -> Path:
    src = _source_dir()
    mesh_out = out / "meshes"
    for obj in sorted((src / "meshes" / "collision").glob("*.obj")):
        _strip_mtllib(obj, mesh_out / "collision" / obj.name)
    tree = ET.parse(src / "panda.urdf")
    root = tree.getroot()
    for link in root.findall("link"):
        name = link.get("name")
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                rel = mesh.get("filename").replace("package://", "")
                if tag == "collision" or variant == "light":
                    rel = rel.replace("meshes/visual/", "meshes/collision/")
                    mesh.set("filename", str((out / rel).resolve()))
                else:
                    mesh.set("filename", str((src / rel).resolve()))
                if tag == "visual":
                    for mat in el.findall("material"):
                        el.remove(mat)
                    if variant == "light":
                        mat = ET.SubElement(el, "material", name=f"{name}_flat")
                        ET.SubElement(mat, "color", rgba=" ".join(f"{c:g}" for c in LIGHT_LINK_COLOURS[name]))
        # collision materials named without a colour confuse some loaders
        for el in link.findall("collision"):
            for mat in el.findall("material"):
                el.remove(mat)
    path = out / f"panda_{variant}.urdf"
    _atomic_write(path, ET.tostring(root, encoding="unicode"))
    return path


def panda_urdf(variant: str = "light") -> Path:
    """Path of the generated Panda URDF (``light`` or ``full``), built on first use."""
    if variant not in ("light", "full"):
        raise ValueError(f"unknown Panda variant {variant!r}; use 'light' or 'full'")
    src = _source_dir() / "panda.urdf"
    stamp = hashlib.sha256(src.read_bytes() + Path(__file__).read_bytes()).hexdigest()[:12]
    out = cache_dir() / f"panda-{stamp}"
    path = out / f"panda_{variant}.urdf"
    if not path.exists():
        _build(variant, out)
    return path
