"""The batched compliant graft's march over the flexion grid (:class:`planner.graft.compliant_batch.CompliantBatch`):
the levels of angles solved outwards from the fixation angle (:meth:`CompliantBatch._levels`), pipelined so that one
Newton solves a level's unloaded states and the level before's loaded ones.

A level's loaded states need its own unloaded states (the load's direction and each guess) and its parents' loaded
states (the guess's graft effect), never the next level's; a level's unloaded states need only its parents'
unloaded states.  So the level's unloaded and the level before's loaded states are independent systems, solved side
by side as rows of one batched Newton: a level costs one Newton call instead of two (a call's fixed cost, ~0.4 ms a
kkt evaluation and the Newton's own, is paid once for both).  The rows' numbers are those of a level-by-level march:
every row is its own system, and the pairs, guesses and codes are the same (a pair that fails under a level's load is
dropped from the next level, whose unloaded states it was already solved in: those are set to NaN, as never solved)."""

from __future__ import annotations

import numpy as np


def _rest_effect(batch, at, rows, z_rest, z_load):
    """The graft's effect on the unloaded states at angles ``at`` (index -1: the fixation state) of the pairs ``rows``:
    the differences from the intact knee's."""
    return z_rest[at, rows] - batch.rest_guess[at]


def _load_effect(batch, at, rows, z_rest, z_load):
    """The graft's effect on the states' response to the load (NaN at index -1: the fixation state has no loaded one)."""
    return (z_load[at, rows] - z_rest[at, rows]) - (batch.load_guess[at] - batch.rest_guess[at])


def extrapolated(batch, effect, part, z_rest, z_load):
    """``effect`` (:func:`_rest_effect` or :func:`_load_effect`) at the parent angles of the rows of ``part``,
    extrapolated linearly in flexion to their angles from the parent's parent (-2: none) where there is one."""
    js, parents, grands, rows = part["js"], part["parents"], part["grands"], part["rows"]
    out = effect(batch, parents, rows, z_rest, z_load)
    has = grands > -2
    if np.any(has):
        angle = np.append(batch.flexion, batch.fixation)
        g, span = grands[has], angle[parents[has]] - angle[grands[has]]
        s = (angle[js[has]] - angle[parents[has]]) / np.where(np.abs(span) > 1e-9, span, np.inf)  # 0 where no span
        s = np.where(np.abs(s) <= 2.0, s, 0.0)[:, None]
        step = s * (out[has] - effect(batch, g, rows[has], z_rest, z_load))
        out[has] += step if effect is _rest_effect else np.where((g >= 0)[:, None], step, 0.0)  # -1: no loaded state
    return out


_KEPT = ("planes_psi", "planes_moves", "planes_s")


def _level(batch, level, parent_of, pairs, z_rest, z_load, kept) -> dict:
    """A level's unloaded rows (angle-major: each angle's pairs), their parents and guesses (and the parents' planes
    where ``kept`` has them: :func:`_unloaded_done`)."""
    parent_of.update(level)
    part = dict(js=np.repeat([j for j, _ in level], len(pairs)), rows=np.tile(pairs, len(level)), k=len(level),
                parents=np.repeat([p for _, p in level], len(pairs)), pairs=pairs,
                grands=np.repeat([parent_of[p] if batch.extrapolate else -2 for _, p in level], len(pairs)))
    part["z"] = batch.rest_guess[part["js"]] + extrapolated(batch, _rest_effect, part, z_rest, z_load)
    if kept:
        part["planes"] = [kept[key][part["parents"], part["rows"]] for key in _KEPT]
    return part


def _solve(batch, parts, t, f, l0, kg):
    """One batched Newton over the parts' rows (the unloaded ones without load, the loaded ones under the batch's load
    along their unloaded states' anterior axes), their planes carried in from the parts' "planes" where they have
    them; [(z, converged, final evaluation)] per part."""
    from ..model.planes import Planes

    js, rows = (np.concatenate([p[key] for p in parts]) for key in ("js", "rows"))
    loads = np.concatenate([np.full(len(p["js"]), batch.load if "d" in p else 0.0) for p in parts])
    dirs = np.concatenate([p["d"] if "d" in p else np.zeros((len(p["js"]), 3)) for p in parts])
    planes = None
    if all("planes" in p for p in parts):
        planes = Planes.seeded(*(np.concatenate([p["planes"][i] for p in parts]) for i in range(len(_KEPT))))
    z, conv, out = batch._states(np.concatenate([p["z"] for p in parts]), js, t[rows], f[rows], l0[rows], kg[rows],
                                 loads, dirs, planes)
    cuts = np.cumsum([0] + [len(p["js"]) for p in parts])
    return [(z[a:b], conv[a:b], {key: v[a:b] for key, v in out.items()}) for a, b in zip(cuts[:-1], cuts[1:])]


def _loaded_done(batch, part, solved, code, z_load, force, att):
    """A level's loaded states in: their arrays (NaN for the dropped pairs) and the pairs' codes, angle by angle (the
    unloaded state's failure before the loaded one's)."""
    z, conv, out = solved
    c = np.where(part["code"] > 0, part["code"], batch._codes(z, conv, out))
    keep = ~part["drop"][:, None]
    js, rows = part["js"], part["rows"]
    z_load[js, rows] = np.where(keep, z[:, :5 + batch.nc], np.nan)
    force[rows, js] = np.where(keep[:, 0], out["fibre_forces"][:, 0], np.nan)
    att[rows, js] = np.where(keep[:, 0], np.einsum("mi,mi->m", part["d"], out["load_point"] - part["point"]), np.nan)
    pairs = part["pairs"]
    for c_angle in c.reshape(part["k"], len(pairs)):  # a pair's code: its first failure in march order
        code[pairs] = np.where(code[pairs] == 0, c_angle, code[pairs])


def _unloaded_done(batch, part, solved, code, z_rest, kept) -> dict:
    """A level's unloaded states in (after the level before's loaded ones: a pair that failed there is dropped):
    the part made the level's loaded rows (their planes carried in from these states' where their Newton carried
    planes, also kept in ``kept`` by (angle, pair) for the next levels: index -1, the fixation's, has none), its pairs
    that go on to the next level in "next"."""
    z, conv, out = solved
    part["drop"] = code[part["rows"]] != 0
    z_rest[part["js"], part["rows"]] = np.where(part["drop"][:, None], np.nan, z[:, :5 + batch.nc])
    if _KEPT[0] in out:
        part["planes"] = [out[key] for key in _KEPT]
        for key in _KEPT:
            if key not in kept:
                kept[key] = np.full((len(batch.flexion) + 1, len(code)) + out[key].shape[1:], np.nan)
            kept[key][part["js"], part["rows"]] = out[key]
    part.update(z0=z, d=out["R"][:, :, 0], point=out["load_point"],
                code=batch._codes(z, conv, out, batch.passive_p[part["js"]]))
    failed = np.any(part["code"].reshape(part["k"], -1) > 0, axis=0) | (code[part["pairs"]] != 0)
    part["next"] = part["pairs"][~failed]
    return part


def march(batch, t, f, l0, kg, code, z_rest, z_load, force, att) -> None:
    """Every grid angle's unloaded and loaded states of the pairs with ``code`` 0 (their fixation states in
    ``z_rest[-1]``), each level from its parents' (:meth:`CompliantBatch._levels`), pipelined; ``code``, the states,
    graft forces and ATT filled in place."""
    parent_of, prev = {-1: -2}, None
    kept = {}  # the unloaded states' planes (:func:`_unloaded_done`)
    for level in batch._levels() + [None]:
        pairs = np.flatnonzero(code == 0) if prev is None else prev["next"]
        cur = _level(batch, level, parent_of, pairs, z_rest, z_load, kept) if level is not None and len(pairs) else None
        if cur is None and prev is None:
            break
        if prev is not None:  # the loaded guesses: the unloaded state, the intact knee's response, the graft's effect
            effect = extrapolated(batch, _load_effect, prev, z_rest, z_load)
            js = prev["js"]
            prev["z"] = prev["z0"] + batch.load_guess[js] - batch.rest_guess[js] + np.where((prev["parents"] >= 0)[:, None],
                                                                                             effect, 0.0)
        solved = _solve(batch, [p for p in (cur, prev) if p is not None], t, f, l0, kg)
        if prev is not None:
            _loaded_done(batch, prev, solved[-1], code, z_load, force, att)
        prev = _unloaded_done(batch, cur, solved[0], code, z_rest, kept) if cur is not None else None
