"""Build ``anatomy/data/lenhart2015.toml`` from the vendored ``anatomy/sources/lenhart2015/`` (the OpenSim-JAM model
and its meshes), by the importer (:func:`planner.app.knee_cli.import_knee`) and the mesh fits
(:mod:`anatomy.mesh_fits`):

    python -m studies.lenhart2015.make_knee           # writes the knee file
    python -m studies.lenhart2015.make_knee --check   # exit 1 if the bundled file is not what this builds

The 55 strands that join femur and tibia are imported as published (stiffness, slack length: never retuned); the
ITB (its path runs through the pelvis) and the patellar structures (they do not span the tibiofemoral joint) are
left out.  Joint compression 10 N along the tibial long axis (the project's default for the compliant knee: it
makes the unloaded state unique; the study reports the sensitivity to 50 N).  "Held at rest" is measured from the
intact compliant knee's own unloaded states (``rest_reference = "intact"``): its five-link motion is derived from the
strands (2.6-5.5 mm from their rest over 15-90 deg), so it is no reference for them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "anatomy" / "sources" / "lenhart2015"
OUT = ROOT / "anatomy" / "data" / "lenhart2015.toml"
MESHES = {"femur": "lenhart2015-R-femur-subchondral-bone.stl", "cartilage": "lenhart2015-R-tibia-cartilage.stl",
          "subchondral": "lenhart2015-R-tibia-subchondral-bone.stl", "bone": "lenhart2015-R-tibia-bone.stl"}
EXCLUDE = ("ITB1",)
COMPRESSION_N = 10.0
#: the measured strands define the passive motion; the five-link motion is derived from them (see the docstring)
REST_REFERENCE = "intact"


def fits():
    """(the contacts-file dict, the fits) from the meshes."""
    from anatomy import mesh_fits as mf
    from anatomy.meshes import read_stl

    m = {k: read_stl(SOURCE / "meshes" / v) for k, v in MESHES.items()}
    cond = {side: mf.condyle(m["femur"], side) for side in ("medial", "lateral")}
    plat = {"medial": mf.plateau(m["cartilage"], "medial", "sphere"), "lateral": mf.plateau(m["cartilage"], "lateral", "plane")}
    lm = mf.landmarks(m["femur"], m["subchondral"], m["bone"], cond["medial"], cond["lateral"])
    gaps = {side: mf.gap_at_reference(cond[side], plat[side]) for side in cond}
    comments = ["Contacts fitted by anatomy.mesh_fits on the vendored meshes (subchondral femur + "
                f"{mf.CARTILAGE * 1e3:g} mm of cartilage; tibial cartilage):"]
    comments += ["  " + f.describe() for f in (*cond.values(), *plat.values())]
    comments += [f"  gap at the MRI pose (frames coinciding): medial {gaps['medial'] * 1e3:.2f} mm, lateral "
                 f"{gaps['lateral'] * 1e3:.2f} mm (< 0: the fits overlap there)",
                 "Landmarks (anatomy.mesh_fits): plateau extremes of the tibial bone at the joint line (measured); "
                 "the notch outlet (measured); Blumensaat's line LAID through it at the mean 37.5 deg to the femoral "
                 "shaft -- the meshes have no notch roof; its deep end and the notch floor from the lateral condyle.",
                 "Held at rest (rest_reference = \"intact\"): an unloaded state's distance is measured from the intact "
                 "compliant knee's own unloaded state at that flexion, not from the five-link motion derived from it."]
    extra = {"contact": [mf.contact(side, cond[side], plat[side]) for side in ("medial", "lateral")],
             "landmarks": {k: [round(float(v) * 1e3, 6) for v in p] for k, p in lm.items()},
             "compliance": {"joint_compression_N": COMPRESSION_N, "contact_stiffness_N_per_mm": 0.0,
                            "load_point_mm": [0.0, 0.0, 0.0], "rest_reference": REST_REFERENCE},
             "source": "anatomy.mesh_fits on the vendored meshes", "comments": comments}
    return extra, {"condyles": cond, "plateaus": plat, "gaps": gaps, "landmarks": lm}


def build() -> str:
    from planner.app.knee_cli import import_knee

    extra, _ = fits()
    text, _, _, _ = import_knee(SOURCE / "lenhart2015.osim", extra, "lenhart2015", exclude=EXCLUDE,
                                extra_source="anatomy.mesh_fits on the vendored meshes (studies.lenhart2015.make_knee)")
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.lenhart2015.make_knee", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="compare with the bundled file instead of writing it")
    args = ap.parse_args(argv)
    from anatomy import AclplanError

    try:
        text = build()
    except AclplanError as exc:  # a knee the rule cannot make: one line, nothing written
        print(f"aclplan: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    if args.check:
        same = OUT.exists() and OUT.read_text() == text
        print(f"{OUT.relative_to(ROOT)} is {'up to date' if same else 'NOT what the builder makes: regenerate it'}")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    sys.exit(main())
