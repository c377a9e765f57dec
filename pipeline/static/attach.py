"""Markers the model does not know, attached to a segment from the static trial.

SIMM expects the user to add every extra marker (technical clusters, wands, a lab's
own tracking markers) to the model by hand in the Marker Editor; until then the
Motion Module ignores it.  Sports and clinical labs that track segments with
clusters (CAST, Cappozzo et al. 1995; IOR, Leardini et al. 2007) put the anatomical
markers on for the static trial only, so a leg tracked by clusters alone is *not
observed at all* in IK.  This step attaches such markers automatically (a
departure from SIMM, ``docs/architecture.md``; method in ``docs/algorithms.md``
"Attached markers"):

1. **Candidates**: every batch column present in the subject's static trial that
   feeds no model marker (a name without a keyword, or a keyword the model has no
   marker for).
2. **Static pose**: at the fitted static pose, the distance from the marker to each
   candidate segment's *bone* -- the line segments from its origin to each child
   joint (a leaf: to the centroid of its model markers).  Candidate segments are
   those of the loaded parts that carry model markers.  The nearest bone wins when
   it is clearly nearer than the next (:data:`STATIC_MARGIN`, :data:`STATIC_RATIO`).
3. **Rigidity** over the subject's motion trials: the spread of the marker's
   distance to each reference marker of a segment (its model markers, and the
   candidates the static pose placed there clearly), median over the references.
   A marker rigid with one segment only is attached to it (this overrides a static
   decision when the static pose named a segment it moves against); a marker
   rigid with none but moving against every segment with references is not
   attached.
4. **Name hints** (Thigh, Shank/Tib, Foot/Heel, UA, FA, ...) break a tie between
   segments that the geometry cannot separate -- never more.

The offset is measured like an optional marker's, ``o = R_seg^T (y - p_seg)`` at the
fitted pose; in IK the marker is an optional marker weighing ``[static] attached_weight``
times the mean weight of its segment's model markers.  Everything is per subject: subjects of one batch may carry
different extra markers, or the same name on different segments.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..io.batch import SessionBatch
from ..model.spec import Marker, Model

__all__ = [
    "Attachment",
    "AttachResult",
    "attach_markers",
    "AttachOptions",
    "attach_candidates",
    "natural_key",
    "decide_attachments",
    "segment_bones",
    "bone_distances",
    "segment_spread",
    "name_part",
]

#: the nearest bone decides alone when the runner-up is at least this much farther (m) ...
STATIC_MARGIN = 0.03
#: ... and at least this many times as far
STATIC_RATIO = 1.5
#: a segment is "clearly" more rigid than another when its spread is this many times smaller
RIGID_RATIO = 2.0
#: distances over at most this many frames per motion trial (evenly spaced) for the spread
MAX_RIGIDITY_FRAMES = 1000
#: a pair needs this many frames with both markers for its spread to count
MIN_RIGIDITY_FRAMES = 20
#: normal-consistent spread from the interquartile range (robust to the odd mislabelled frame)
_IQR_TO_SD = 1.0 / 1.349

#: body parts named in marker names (tie-breaks only) and the segment names that are them
_PARTS = {
    "thigh": (r"thigh|femur|fem(?![a-z])|th\d|thi(?![a-z])", r"femur|thigh"),
    "shank": (r"shank|shin|tibia|tib|tb\d|sh\d|calf|leg", r"tibia|shank|fibula|leg"),
    "foot": (r"foot|heel|calc|cal(?![a-z])|mt\d|meta|toe|hallux|mid(?:foot)?", r"foot|calcn|toes|talus"),
    "upper_arm": (r"upper.?arm|uarm|ua\d|humer|bicep|tricep", r"humer|upper.?arm|uarm"),
    "forearm": (r"fore.?arm|farm|fa\d|fa(?=[a-z])|radius|ulna|wrist", r"ulna|radius|fore.?arm|lower.?arm"),
    "hand": (r"hand|fin|thumb|mcp|knuckle", r"hand|metacarp|finger|thumb|index|middle|ring|little"),
    "pelvis": (r"pelv|iliac|ilium|crest|sacr|asis|psis|hip", r"pelvis|sacrum"),
    "trunk": (
        r"thorax|trunk|chest|back|stern|clav|spine|t\d\d?(?![a-z])|c7|scap",
        r"thorax|torso|trunk|chest|spine|clavicle|scapula",
    ),
    "head": (r"head|hd(?![a-z])|temple|ear|forehead", r"head|skull|cerv"),
}


@dataclass(frozen=True)
class AttachOptions:
    """``max_distance`` (m): farther than this from every bone -> not attached;
    ``max_rigidity`` (m): a spread above it is "moving against" the segment."""

    max_distance: float = 0.25
    max_rigidity: float = 0.01


@dataclass(frozen=True)
class Attachment:
    """What was decided for one candidate marker of one subject.

    ``name`` the trial's spelling, ``column`` its batch column; ``segment`` (None: not
    attached) and ``how`` ("static pose", "static pose + rigidity", "rigidity",
    "static pose + name hint", ...); ``distance`` (m) from the marker to that segment's
    bone at the fitted pose (to the nearest bone when not attached); ``confidence``
    in [0, 1] (1 - nearest / runner-up of the deciding measure); ``rigidity`` (m) the
    spread against the chosen segment over the motion trials (NaN: not measured);
    ``runner_up`` the next segment; ``reason`` why it was not attached.
    """

    name: str
    column: int
    segment: str | None
    how: str
    distance: float
    confidence: float
    rigidity: float = math.nan
    runner_up: str | None = None
    reason: str = ""
    in_motion: bool = True

    @property
    def attached(self) -> bool:
        return self.segment is not None

    def as_dict(self) -> dict:
        def num(v: float, nd: int = 4):
            return None if not math.isfinite(v) else round(float(v), nd)

        out: dict[str, object] = {"name": self.name, "segment": self.segment, "how": self.how}
        out.update(
            distance_m=num(self.distance),
            confidence=num(self.confidence, 3),
            rigidity_m=num(self.rigidity, 5),
            runner_up=self.runner_up,
        )
        if self.reason:
            out["reason"] = self.reason
        out["in_motion"] = self.in_motion
        return out


def natural_key(name: str) -> tuple:
    """Sort key: case-insensitive, digit runs as numbers (``TH2`` before ``TH10``)."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name.lower()))


def attach_candidates(
    batch: SessionBatch, present: torch.Tensor, cols: torch.Tensor, ok: torch.Tensor
) -> list[list[int]]:
    """Per subject, the batch columns present in its static (``present (S, K)``) that feed
    no model marker (``cols (S, M)``); none for subjects not ``ok (S,)``."""
    S, K = present.shape
    out: list[list[int]] = []
    for s in range(S):
        if not bool(ok[s]):
            out.append([])
            continue
        used = set(cols[s][cols[s] >= 0].tolist())
        out.append([k for k in range(K) if bool(present[s, k]) and k not in used])
    return out


def segment_bones(
    model: Model, seg_p: torch.Tensor, marker_xyz: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Bones at the fitted pose: ``a (S, Nb, 3)``, ``b (S, Nb, 3)`` end points and
    ``seg (Nb,)`` the segment of each.

    ``seg_p (S, Nseg, 3)`` segment origins, ``marker_xyz (S, M, 3)`` model markers at
    the fitted pose (scaled model offsets).  A segment's bones run from its origin to
    each child's origin; a leaf's from its origin to the centroid of its markers (a
    leaf without markers: its origin, a point).
    """
    seg_ix = model.segment_index
    children: dict[int, list[int]] = {}
    for j in model.joints:
        children.setdefault(seg_ix[j.parent], []).append(seg_ix[j.child])
    by_seg: dict[int, list[int]] = {}
    for m, mk in enumerate(model.markers):
        by_seg.setdefault(seg_ix[mk.segment], []).append(m)
    a, b, seg = [], [], []
    for g in range(1, len(model.segments)):  # not ground
        ends = [seg_p[:, c] for c in children.get(g, [])]
        if not ends:
            ms = by_seg.get(g)
            ends = [marker_xyz[:, ms].mean(1)] if ms else [seg_p[:, g]]
        for e in ends:
            a.append(seg_p[:, g])
            b.append(e)
            seg.append(g)
    return torch.stack(a, 1), torch.stack(b, 1), torch.tensor(seg, dtype=torch.long)


def bone_distances(
    points: torch.Tensor, a: torch.Tensor, b: torch.Tensor, seg: torch.Tensor, n_segments: int
) -> torch.Tensor:
    """``points (P, 3)`` against bones ``a, b (Nb, 3)`` of segments ``seg (Nb,)``:
    ``(P, n_segments)`` distance to the nearest bone of each segment (inf: none)."""
    ab = b - a  # (Nb, 3)
    L2 = (ab * ab).sum(-1)  # (Nb,)
    ap = points.unsqueeze(1) - a.unsqueeze(0)  # (P, Nb, 3)
    t = torch.where(L2 > 0, (ap * ab).sum(-1) / L2.clamp_min(1e-30), torch.zeros_like(L2))
    t = t.clamp(0.0, 1.0)
    d = (ap - t.unsqueeze(-1) * ab).norm(dim=-1)  # (P, Nb)
    out = torch.full((points.shape[0], n_segments), math.inf, dtype=points.dtype)
    return out.scatter_reduce(1, seg.unsqueeze(0).expand_as(d), d, reduce="amin", include_self=True)


def _motion_frames(batch: SessionBatch, s: int, columns: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Subject ``s``'s motion frames of ``columns``: ``xyz (F, n, 3)``, ``valid (F, n)``
    (at most :data:`MAX_RIGIDITY_FRAMES` evenly spaced frames per trial)."""
    idx = torch.tensor(list(columns), dtype=torch.long)
    xs, vs = [], []
    for tb in batch.motions:
        if not bool(tb.present[s]):
            continue
        n = int(tb.n_frames[s])
        if n == 0:
            continue
        step = max(1, math.ceil(n / MAX_RIGIDITY_FRAMES))
        f = torch.arange(0, n, step)
        xs.append(tb.positions[s][f][:, idx].to(torch.float64))
        vs.append(tb.mask[s][f][:, idx])
    if not xs:
        return torch.zeros(0, len(idx), 3, dtype=torch.float64), torch.zeros(0, len(idx), dtype=torch.bool)
    return torch.cat(xs), torch.cat(vs)


def _robust_sd(x: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Interquartile range / 1.349 along ``dim`` (NaN ignored)."""
    q = torch.nanquantile(x, torch.tensor([0.25, 0.75], dtype=x.dtype), dim=dim)
    return (q[1] - q[0]) * _IQR_TO_SD


def segment_spread(X: torch.Tensor, V: torch.Tensor, x: torch.Tensor, v: torch.Tensor) -> float:
    """Rigidity (m) of one marker against one segment's reference markers: the median over
    the references of the robust spread (interquartile range / 1.349) over the frames of
    the marker's distance to each.

    ``X (F, n, 3)``, ``V (F, n)`` the references' motion frames, ``x (F, 3)``, ``v (F,)`` the
    marker's.  NaN when no reference shares :data:`MIN_RIGIDITY_FRAMES` frames with it.
    Distances, not a rigid fit of the references: one mislabelled or skin-sliding
    reference moves a Kabsch frame (and so every marker in it) but only its own distance,
    which the median then ignores (Fukuchi's running trial swaps R.MT1 and R.MT5).
    """
    d = (x.unsqueeze(1) - X).norm(dim=-1)  # (F, n)
    both = V & v.unsqueeze(1)
    d = torch.where(both, d, torch.full_like(d, math.nan))
    sd = _robust_sd(d)
    sd = torch.where(both.sum(0) >= MIN_RIGIDITY_FRAMES, sd, torch.full_like(sd, math.nan))
    sd = sd[torch.isfinite(sd)]
    return float(sd.median()) if sd.numel() else math.nan


def name_part(name: str) -> str | None:
    """The body part a marker name suggests (``_PARTS`` keys), or None (ambiguous or none)."""
    low = name.lower()
    # the side letter is not part of a word: "RTH1" -> "th1", "L.Thigh" -> "thigh"
    low = re.sub(r"^(?:r|l|right|left)(?=[._\- ]|[A-Z0-9]|[a-z]{2})", "", low) if low[:1] in "rl" else low
    hits = [p for p, (pat, _) in _PARTS.items() if re.search(pat, low)]
    return hits[0] if len(hits) == 1 else None


def _segment_parts(model: Model) -> list[str | None]:
    out: list[str | None] = []
    for sgm in model.segments:
        low = sgm.name.lower()
        hits = [p for p, (_, pat) in _PARTS.items() if re.search(pat, low)]
        out.append(hits[0] if len(hits) == 1 else None)
    return out


@dataclass
class _Candidate:
    column: int
    name: str
    d: torch.Tensor  # (Nseg,) distance to each segment's bone (inf: not a candidate segment)
    order: list[int]  # candidate segments by distance
    static_pick: int | None = None


def _static_pick(d: torch.Tensor, order: list[int], opts: AttachOptions) -> int | None:
    if not order or not float(d[order[0]]) <= opts.max_distance:
        return None
    if len(order) == 1:
        return order[0]
    d1, d2 = float(d[order[0]]), float(d[order[1]])
    return order[0] if d2 - d1 >= STATIC_MARGIN and d2 >= STATIC_RATIO * d1 else None


def _conf(best: float, second: float) -> float:
    if not math.isfinite(second) or second <= 0:
        return 1.0
    return max(0.0, min(1.0, 1.0 - best / second))


def decide_attachments(
    model: Model,
    batch: SessionBatch,
    s: int,
    columns: Sequence[int],
    names: Sequence[str],
    static_mean: torch.Tensor,
    seg_p: torch.Tensor,
    marker_xyz: torch.Tensor,
    segment_ok: torch.Tensor,
    references: dict[int, list[int]],
    opts: AttachOptions,
) -> list[Attachment]:
    """Decide the segment of each candidate of subject ``s`` (see the module docstring).

    ``columns``/``names`` the candidates' batch columns and spellings, ``static_mean (K, 3)``
    the subject's static averages of every batch column; ``seg_p (Nseg, 3)`` and ``marker_xyz (M, 3)`` the fitted pose;
    ``segment_ok (Nseg,)`` the candidate segments; ``references`` segment -> batch columns
    of its model markers (paired, on a loaded part).
    """
    if not columns:
        return []
    nseg = len(model.segments)
    a, b, bseg = segment_bones(model, seg_p.unsqueeze(0), marker_xyz.unsqueeze(0))
    keep = segment_ok[bseg]
    D = bone_distances(static_mean[list(columns)], a[0][keep], b[0][keep], bseg[keep], nseg)  # (n, Nseg)
    cands: list[_Candidate] = []
    for i, (k, nm) in enumerate(zip(columns, names)):
        order = [g for g in torch.argsort(D[i]).tolist() if math.isfinite(float(D[i, g]))]
        c = _Candidate(k, nm, D[i], order)
        c.static_pick = _static_pick(D[i], order, opts)
        cands.append(c)
    # references per segment: its model markers and the candidates the static pose placed
    refs = {g: list(v) for g, v in references.items()}
    for c in cands:
        if c.static_pick is not None:
            refs.setdefault(c.static_pick, []).append(c.column)
    ref_cols = sorted({k for v in refs.values() for k in v} | {c.column for c in cands})
    pos = {k: i for i, k in enumerate(ref_cols)}
    xyz, valid = _motion_frames(batch, s, ref_cols)
    parts = _segment_parts(model)
    seg_names = [sg.name for sg in model.segments]
    out: list[Attachment] = []
    for c in cands:
        near = [g for g in c.order if float(c.d[g]) <= opts.max_distance]
        ci = pos[c.column]
        rig: dict[int, float] = {}
        for g in near:
            rs = [k for k in refs.get(g, []) if k != c.column]
            if not rs or xyz.shape[0] == 0:
                continue
            ri = [pos[k] for k in rs]
            v = segment_spread(xyz[:, ri], valid[:, ri], xyz[:, ci], valid[:, ci])
            if math.isfinite(v):
                rig[g] = v
        in_motion = bool(valid[:, ci].any())
        out.append(
            dataclasses.replace(_decide(c, near, rig, parts, seg_names, opts, in_motion), in_motion=in_motion)
        )
    return out


def _decide(
    c: _Candidate,
    near: list[int],
    rig: dict[int, float],
    parts: list[str | None],
    seg_names: list[str],
    opts: AttachOptions,
    in_motion: bool,
) -> Attachment:
    """One candidate's verdict from its static distances ``c.d`` and the rigidity spreads
    ``rig`` (segment -> m, only segments with reference markers in the motion trials).

    1. Rigid with one segment clearly more than with any other: that segment.
    2. Rigid with several alike: the static pose's pick among them, else the most rigid
       one if it is also the nearest, else a name hint.
    3. Rigid with none: the static pose's pick unless the marker moves against that very
       segment; with no clear pick, a name hint among the nearest segments that could
       not be tested; else not attached (ambiguous / moving against every segment).
    """
    d, nm = c.d, c.name

    def att(g: int, how: str, conf: float, runner: int | None) -> Attachment:
        return Attachment(
            nm,
            c.column,
            seg_names[g],
            how,
            float(d[g]),
            conf,
            rig.get(g, math.nan),
            None if runner is None else seg_names[runner],
        )

    def no(reason: str) -> Attachment:
        g = c.order[0] if c.order else None
        return Attachment(
            nm,
            c.column,
            None,
            "not attached",
            float(d[g]) if g is not None else math.inf,
            0.0,
            rig.get(g, math.nan) if g is not None else math.nan,
            None if g is None else seg_names[g],
            reason,
        )

    def mm(v: float) -> str:
        return f"{1000 * v:.0f} mm" if v >= 0.01 else f"{1000 * v:.1f} mm"

    if not near:
        if not c.order:
            return no("no segment of a loaded part to attach it to")
        g = c.order[0]
        return no(
            f"{mm(float(d[g]))} from the nearest bone ({seg_names[g]}): farther than "
            f"attach_max_distance ({mm(opts.max_distance)}) from every segment"
        )
    g1 = near[0]
    g2 = near[1] if len(near) > 1 else None
    static_conf = _conf(float(d[g1]), float(d[g2]) if g2 is not None else math.inf)
    pick = c.static_pick
    rigid = sorted((v, g) for g, v in rig.items() if v <= opts.max_rigidity)
    if rigid:  # 1. and 2.
        v1, gr = rigid[0]
        second = min((v for g, v in rig.items() if g != gr), default=math.inf)

        def conf_of(v: float) -> float:
            return _conf(v, second)

        if second >= RIGID_RATIO * v1 or second > opts.max_rigidity:
            conf = _conf(v1, second)
            if pick == gr:
                return att(gr, "static pose + rigidity", max(static_conf, conf), g2 if gr == g1 else g1)
            how = "rigidity" if pick is None else f"rigidity (the static pose is nearer {seg_names[pick]})"
            return att(gr, how, conf, g1 if gr != g1 else g2)
        tied = [g for v, g in rigid if v <= RIGID_RATIO * v1]
        if pick in tied:
            return att(pick, "static pose (rigid with several segments)", static_conf, g2)
        if gr == g1:  # the most rigid segment is also the nearest: weak evidence that agrees
            return att(gr, "static pose + rigidity (both weak)", 0.5 * max(static_conf, conf_of(v1)), g2)
        hint = _by_name(nm, tied, parts)
        if hint is not None:
            return att(hint, "name hint (rigid with several segments)", 0.5 * static_conf, g1)
        return no("ambiguous: equally rigid with " + ", ".join(seg_names[g] for g in tied))
    # 3. rigid with no segment
    limit = f"attach_max_rigidity {mm(opts.max_rigidity)}"
    if pick is not None:
        if pick in rig:
            return no(
                f"moves against {seg_names[pick]} (spread {mm(rig[pick])} against its markers, "
                f"more than {limit}) and is rigid with no other segment"
            )
        why = "" if in_motion else " (static only: not in any motion trial)"
        if in_motion and not rig:
            why = " (no reference markers in the motion trials to test rigidity)"
        return att(pick, "static pose" + why, static_conf, g2)
    d1 = float(d[g1])
    tied = [g for g in near if float(d[g]) - d1 < STATIC_MARGIN or float(d[g]) < STATIC_RATIO * d1]
    untested = [g for g in tied if g not in rig]
    if not untested:
        return no(
            "moves against every segment it could be on ("
            + ", ".join(f"{seg_names[g]} {mm(rig[g])}" for g in tied)
            + f"; {limit})"
        )
    hint = _by_name(nm, untested, parts)
    if hint is not None:
        return att(hint, "static pose + name hint", 0.5 * static_conf, g1 if hint != g1 else g2)
    return no(
        "ambiguous: "
        + ", ".join(f"{mm(float(d[g]))} from {seg_names[g]}" for g in tied[:3])
        + ("" if in_motion else "; not in any motion trial to test rigidity")
    )


def _by_name(name: str, segments: list[int], parts: list[str | None]) -> int | None:
    part = name_part(name)
    if part is None:
        return None
    hits = [g for g in segments if parts[g] == part]
    return hits[0] if len(hits) == 1 else None


@dataclass(frozen=True, eq=False)
class AttachResult:
    """The attached markers of a batch (A of them: the union over subjects, one per
    batch column and segment).

    ``model`` the model with the A markers appended (names: the first subject's spelling,
    made unique); ``columns (S, M + A)`` the batch column feeding each marker per subject
    (-1: none); ``attached (S, A)``; ``offsets (S, A, 3)`` measured in the scaled segment
    frames (0 where not attached); ``spelling (S, A)`` each subject's own name (None where
    not attached); ``records`` per subject every candidate's :class:`Attachment`.
    """

    model: Model
    n_base: int
    columns: torch.Tensor
    attached: torch.Tensor
    offsets: torch.Tensor
    spelling: tuple[tuple[str | None, ...], ...]
    records: tuple[tuple[Attachment, ...], ...]


def _candidate_segments(model: Model, loaded: dict[str, bool]) -> torch.Tensor:
    """``(Nseg,)`` bool: segments of loaded parts that carry model markers (the model's
    marker set names the segments a lab tracks; ``talus``, ``lumbar`` and the like carry
    none).  A model without markers: every segment of a loaded part but ground."""
    has = {mk.segment for mk in model.markers}
    ok = [
        i > 0 and (sg.component is None or loaded.get(sg.component, False)) and (not has or sg.name in has)
        for i, sg in enumerate(model.segments)
    ]
    return torch.tensor(ok, dtype=torch.bool)


def attach_markers(
    model: Model,
    batch: SessionBatch,
    mean: torch.Tensor,
    present: torch.Tensor,
    source_names: Sequence,
    cols: torch.Tensor,
    scale: torch.Tensor,
    seg_R: torch.Tensor,
    seg_p: torch.Tensor,
    model_markers: torch.Tensor,
    loaded: Sequence[dict[str, bool]],
    marker_active: torch.Tensor,
    ok: torch.Tensor,
    *,
    weight: float,
    opts: AttachOptions,
) -> AttachResult:
    """Candidates, decisions and the extended model of every subject (module docstring).

    ``mean (S, K, 3)``, ``present (S, K)`` the static averages and presence; ``cols (S, M)``
    the model markers' batch columns; ``scale (S, Nseg, 3)``; ``seg_R (S, Nseg, 3, 3)``, ``seg_p (S, Nseg, 3)``,
    ``model_markers (S, M, 3)`` the fitted pose; ``loaded[s]`` component -> loaded;
    ``marker_active (S, M)``; ``ok (S,)`` subjects with a static result.
    """
    S = mean.shape[0]
    cands = attach_candidates(batch, present, cols, ok)
    labels = batch.keywords.names
    seg_ix = model.segment_index
    records: list[tuple[Attachment, ...]] = []
    for s in range(S):
        names = [
            (source_names[s][k] if source_names and source_names[s] and source_names[s][k] else labels[k])
            for k in cands[s]
        ]
        refs: dict[int, list[int]] = {}
        for m, mk in enumerate(model.markers):
            k = int(cols[s, m])
            if k >= 0 and bool(marker_active[s, m]):
                refs.setdefault(seg_ix[mk.segment], []).append(k)
        records.append(
            tuple(
                sorted(
                    decide_attachments(
                        model,
                        batch,
                        s,
                        cands[s],
                        names,
                        mean[s],
                        seg_p[s],
                        model_markers[s],
                        _candidate_segments(model, loaded[s]),
                        refs,
                        opts,
                    ),
                    key=lambda a: natural_key(a.name),
                )
            )
        )
    # the union: one model marker per (batch column, segment)
    keys: dict[tuple[int, str], int] = {}
    for recs in records:
        for a in recs:
            if a.segment is not None:
                keys.setdefault((a.column, a.segment), len(keys))
    A, M = len(keys), len(model.markers)
    dt = mean.dtype
    attached = torch.zeros(S, A, dtype=torch.bool)
    offsets = torch.zeros(S, A, 3, dtype=dt)
    columns = torch.cat([cols, torch.full((S, A), -1, dtype=cols.dtype)], 1)
    spelling: list[list[str | None]] = [[None] * A for _ in range(S)]
    first: dict[int, tuple[int, str]] = {}
    for s, recs in enumerate(records):
        for a in recs:
            if a.segment is None:
                continue
            i = keys[(a.column, a.segment)]
            g = seg_ix[a.segment]
            attached[s, i] = True
            offsets[s, i] = seg_R[s, g].transpose(0, 1) @ (mean[s, a.column] - seg_p[s, g])
            columns[s, M + i] = a.column
            spelling[s][i] = a.name
            first.setdefault(i, (s, a.name))
    taken = {mk.name for mk in model.markers}
    # an attached marker weighs like its segment's own markers (times ``weight``)
    ws: dict[str, list[float]] = {}
    for mk in model.markers:
        ws.setdefault(mk.segment, []).append(mk.weight)
    seg_w = {g: (sum(v) / len(v) if v else 1.0) for g, v in ws.items()}
    seg_w = {sg.name: seg_w.get(sg.name, 1.0) for sg in model.segments}
    extra = []
    for (_, segment), i in sorted(keys.items(), key=lambda kv: kv[1]):
        s, name = first[i]
        unique, n = name, 1
        while unique in taken:
            n += 1
            unique = f"{name} ({segment})" if n == 2 else f"{name} ({segment} {n})"
        taken.add(unique)
        # the model's own offset (unscaled frame): the first attaching subject's, unscaled
        off = offsets[s, i] / scale[s, seg_ix[segment]]
        extra.append(
            Marker(unique, segment, tuple(float(v) for v in off.tolist()), weight=weight * seg_w[segment])
        )
    ext = dataclasses.replace(model, markers=model.markers + tuple(extra)) if extra else model
    return AttachResult(ext, M, columns, attached, offsets, tuple(tuple(x) for x in spelling), tuple(records))
