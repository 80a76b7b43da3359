"""The synthetic example patient (not a real person's data): the bundled feikes2003 knee placed in a
scanner (LPS, mm) lying supine, at 5 deg of flexion, as a LEFT knee, with condyle and plateau
surface points, the native footprints and the allowed regions drawn as closed curves, and 0.2 mm
of noise on every point; plus a case file whose regions are those curves.

    python -m studies.example_patient [--out DIR]     # default: studies/example_patient/data

Then (the README's walkthrough):

    aclplan knee build DIR/patient.mrk.json --out DIR/patient.toml
    aclplan plan DIR/case.toml --out DIR/plan          # DIR/plan/plan.mrk.json: load it in Slicer
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
FLEXION_DEG, NOISE_MM, SEED = 5.0, 0.2, 2026
ORIGIN_MM = np.array([-95.0, 30.0, -420.0])  # where the knee sits in the scanner (LPS)
REGIONS_MM = {"tibial": (20.0, 14.0), "femoral": (16.0, 13.0)}  # allowed ellipses that hold a 9 mm tunnel (as the demo)

CASE = '''# Example patient case (synthetic): the demo situation on a knee built from scan landmarks.
# Build the knee first:  aclplan knee build patient.mrk.json --out patient.toml
schema = "aclplan-case/1"
name = "example patient (synthetic left knee): native footprints unusable, 9 mm tunnels in the adjacent areas"
knee = "patient.toml"
markups = "patient.mrk.json"   # the closed curves named below are in this file (scan frame)
mode = "native"
flexion_deg = "0:90:5"
fixation_deg = 30.0
load_N = 110.0
tunnel_diameter_mm = 9.0       # the whole tunnel must lie in the regions, clear of the native footprints

[tibial_region]
shape = "curve"                # a closed curve drawn in Slicer, projected onto the footprint's plane
curve = "tibial_region"
exclude_native = true

[femoral_region]
shape = "curve"
curve = "femoral_region"
exclude_native = true
'''


def region_curves(knee, pose) -> dict:
    """The allowed regions as outlines (computation frame, femur frame at the scan pose)."""
    r, p = pose.R, pose.p
    out = {}
    for which, (a, b) in REGIONS_MM.items():
        fp = knee.footprints[which]
        phi = 2 * math.pi * np.arange(32) / 32
        v = np.cross(fp.normal, fp.axis_long)
        pts = fp.centre + 1e-3 * (a * np.cos(phi)[:, None] * fp.axis_long + b * np.sin(phi)[:, None] * v)
        out[f"{which}_region"] = pts @ r.T + p if fp.frame == "tibia" else pts
    return out


def make(out: Path) -> list[Path]:
    import warnings

    from anatomy import load_knee
    from anatomy.synthetic import SUPINE, markups_document
    from planner.model.kinematics import KneeMotion

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("feikes2003")
    pose = KneeMotion(knee).pose(math.radians(FLEXION_DEG))
    doc = markups_document(knee, SUPINE, ORIGIN_MM * 1e-3, side="left", noise=NOISE_MM * 1e-3,
                           rng=np.random.default_rng(SEED), pose=(pose.R, pose.p), extra_curves=region_curves(knee, pose))
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "patient.mrk.json", out / "case.toml"]
    files[0].write_text(json.dumps(doc, indent=1) + "\n")
    files[1].write_text(CASE)
    return files


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.example_patient", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(HERE / "data"), help="folder for patient.mrk.json and case.toml")
    args = p.parse_args(argv)
    for f in make(Path(args.out)):
        print(f"wrote {f}")
    return 0
