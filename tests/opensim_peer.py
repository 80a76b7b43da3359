"""OpenSim 4.6 as a peer, in a process of its own: the lengths and forces of named ligaments of an OpenSim
model at given coordinate values, by OpenSim's own GeometryPath (wrapping included).

Run in a separate interpreter because the opensim wheel bundles a CasADi of its own (for Moco) whose
symbols clash with the casadi package once that is loaded: ``import casadi`` then ``import opensim``
fails in one process.  The JAM-only components (``Smith2018ArticularContactForce``,
``Smith2018ContactMesh``) are removed from the model text first (a regular-expression pass), as the
plain OpenSim wheel does not know them.

    python tests/opensim_peer.py < request.json > answer.json
    request: {"model": path, "coordinates": [names], "poses": [[values]], "ligaments": [names], "repeat": n}
    answer:  {"lengths": [[m]], "forces": [[N], the spring force], "seconds": s}  (seconds: the length loop alone, best of repeat)
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

JAM_ONLY = ("Smith2018ArticularContactForce", "Smith2018ContactMesh")
#: the vendored measured knee and its knee joint's six coordinates (flexion, ab/adduction, rotation, tx, ty, tz)
LENHART_MODEL = Path(__file__).resolve().parents[1] / "anatomy" / "sources" / "lenhart2015" / "lenhart2015.osim"
LENHART_COORDINATES = ("knee_flex_r", "knee_add_r", "knee_rot_r", "knee_tx_r", "knee_ty_r", "knee_tz_r")


class PeerMissing(RuntimeError):
    """The opensim wheel is not installed in this interpreter."""


def available() -> bool:
    return subprocess.run([sys.executable, "-c", "import opensim"], capture_output=True).returncode == 0


def ask(model, coordinates, poses, ligaments, repeat=1) -> dict:
    """The peer's answer (see the module docstring); PeerMissing where opensim cannot be imported."""
    if not available():
        raise PeerMissing("the OpenSim peer is not installed (pip install -e '.[peer]': opensim==4.6)")
    req = {"model": str(model), "coordinates": list(coordinates), "poses": [[float(v) for v in q] for q in poses],
           "ligaments": list(ligaments), "repeat": int(repeat)}
    out = subprocess.run([sys.executable, __file__], input=json.dumps(req), capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"the OpenSim peer failed: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}")
    return json.loads(out.stdout)


def ask_lenhart(poses, ligaments, repeat=1) -> dict:
    """:func:`ask` on the vendored lenhart2015.osim, poses as (flexion, ab/adduction, rotation, tx, ty, tz)."""
    return ask(LENHART_MODEL, LENHART_COORDINATES, poses, ligaments, repeat)


def lenhart_or_skip(poses, ligaments) -> dict:
    """:func:`ask_lenhart` for a test: skipped, saying why, where the wheel is not installed."""
    import pytest

    try:
        return ask_lenhart(poses, ligaments)
    except PeerMissing as exc:
        pytest.skip(str(exc))


def random_poses(n, seed=0):
    """Poses in the physiological range: flexion 0-100 deg, ab/adduction +-5 deg, rotation +-15 deg,
    translations +-6 mm (a knee loaded by a drawer moves about 5-15 mm)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    return np.column_stack([np.radians(rng.uniform(0, 100, n)), np.radians(rng.uniform(-5, 5, n)),
                            np.radians(rng.uniform(-15, 15, n)), rng.uniform(-6e-3, 6e-3, (n, 3))])


def _serve(req) -> dict:
    import opensim

    text = Path(req["model"]).read_text()
    for tag in JAM_ONLY:
        text = re.sub(rf"<{tag}\b.*?</{tag}>", "", text, flags=re.S)
    path = Path(tempfile.mkdtemp()) / "peer.osim"
    path.write_text(text)
    opensim.Logger.setLevelString("error")
    model = opensim.Model(str(path))
    state = model.initSystem()
    cs = model.getCoordinateSet()
    coords = [cs.get(n) for n in req["coordinates"]]
    ligs = [opensim.Blankevoort1991Ligament.safeDownCast(model.getForceSet().get(n)) for n in req["ligaments"]]
    lengths, forces = [], []
    for q in req["poses"]:
        for c, v in zip(coords, q):
            c.setValue(state, v, False)
        model.realizeDynamics(state)
        lengths.append([lig.getLength(state) for lig in ligs])
        forces.append([lig.getSpringForce(state) for lig in ligs])
    best = float("inf")
    for _ in range(max(1, req.get("repeat", 1))):
        t0 = time.perf_counter()
        for q in req["poses"]:
            for c, v in zip(coords, q):
                c.setValue(state, v, False)
            model.realizePosition(state)
            for lig in ligs:
                lig.getLength(state)
        best = min(best, time.perf_counter() - t0)
    return {"lengths": lengths, "forces": forces, "seconds": best}


if __name__ == "__main__":
    json.dump(_serve(json.load(sys.stdin)), sys.stdout)
