"""Trace step -> task graph: the time integration the physics really ran
(paper §3, §4.3, §5.1; docs/runtime.md gives the picture).

Per object ``o`` of a solver group with ``K`` CG iterations (the step's real
count), tasks are submitted in this order; the runtime infers the
dependencies from their access modes:

* setup: the contact tasks of the pairs ``o`` owns (``contact_forces``, the
  initial ``contact_stiffness_product``), ``fem_rotations`` +
  ``fem_internal_forces`` or ``spring_forces``, ``build_rhs``, the initial
  ``*_stiffness_product`` (residual) and ``cg_dot`` (r.r);
* CG iteration k, part a: ``*_stiffness_product`` (with the p update, which
  needs the global r.r), the owned pairs' ``contact_stiffness_product`` (each
  also returns its share of p.q), ``cg_dot`` (p.q);
* CG iteration k, part b: ``cg_vector_ops`` (needs the global p.q: x and r
  updates), ``cg_dot`` (r.r);
* final: ``state_update``.

Partitions (§5.1): one per object and phase.  A group's global reductions
are not separate tasks: the first task after one reads every member's (and
every pair's) partial scalar, which is what cuts the graph there.  An
isolated object therefore has its whole step in ONE partition; an object of
a group of n has 2K + 2 partitions.  A pair's tasks go to the partition of
its lower-numbered object ``a``.

Two choices keep the partitions acyclic, as a real implementation would:
contact tasks write per-pair force / product contributions (``pair.fa``,
``pair.qb``...) that each object then reads, instead of writing the
objects' own vectors; and the CG search direction is double-buffered
(``p0``/``p1``), so a pair task reads its partner's previous direction
rather than waiting for the partner's update.

The partial scalars (``obj.dot_rr``, ``obj.dot_pq``, ``pair.dot_pq``) are
declared host-resident scalars (``DataItem.scalar``): in SOFA's CG the host
computes alpha and beta from them (§4.1's DSM moves data arrays, not these
scalars), each GPU ``cg_dot`` pays its readback in its
duration, a pair's share of p.q is folded into the objects' reduction, and a
kernel receives alpha / beta as arguments, so reading them costs no copy.

Sizes are counts from the trace in the data's stored form, 4 bytes a value:
a task's CPU and GPU implementations work on the same data (§4.3), and the
GPU implementation stores it as SOFA's CUDA types do, float32 values and
int32 indices (``costs/gpu_work.py`` counts the kernels' bytes the same way),
so that is what the DSM copies (§4.1).  A particle vector is particles x 3 x
4 bytes; the state is two vectors; FEM rotations 9 x 4 bytes per element; the
mesh 4 x 4 bytes per element plus the rest positions; a pair's contact list
6 x 4 bytes per contact (two indices, normal, stiffness).  (The physics that
produced the trace ran in float64; only the modelled storage is float32.)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from simsched.errors import ScheduleError
from simsched.runtime.tasks import GraphBuilder, TaskGraph
from simsched.workload.concat import concat_graphs
from simsched.workload.graph_cache import GraphCache, GroupTemplate

#: Bytes per stored value: float32 / int32, as the GPU implementation holds the data.
WORD = 4


def step_graph(trace, step: int, cache: GraphCache | None = None) -> TaskGraph:
    """The task graph of one step of a loaded trace (format 1).

    With a ``cache`` (one per trace), each solver group's part of the graph
    comes from an earlier step's where it can (see :class:`GraphCache`), and
    groups share no data, so the step graph is their concatenation
    (identical to building it whole).
    """
    return _StepBuilder(trace, step).build(cache)


def step_partitions(trace, steps: int | None = None) -> np.ndarray:
    """Each step's partition count, from the trace's groups alone (no graph
    built): 1 for an isolated object, 2K + 2 per member of a group of n > 1
    with K CG iterations (see the module docstring).  The engine's work per
    step grows with it, which is what a sweep weighs its points by."""
    a = trace.arrays
    n = trace.n_steps if steps is None else steps
    members = np.bincount(a["member_group"], minlength=a["group_step"].size)
    per_group = np.where(members > 1, members * (2 * a["group_iterations"] + 2), 1)
    keep = a["group_step"] < n
    return np.bincount(a["group_step"][keep], weights=per_group[keep],
                       minlength=n).astype(np.int64)


def step_graphs(trace, steps=None) -> Iterator[TaskGraph]:
    """One graph per step (all steps by default), built lazily, sharing one
    :class:`GraphCache`."""
    cache = GraphCache()
    for s in range(trace.n_steps) if steps is None else steps:
        yield step_graph(trace, int(s), cache)


class _StepBuilder:
    def __init__(self, trace, step: int) -> None:
        a = trace.arrays
        self.kinds = list(trace.meta["kernel_kinds"])
        self.obj_kind = [("fem", "springs")[int(k)] for k in a["object_kind"]]
        self.particles = a["object_particles"].tolist()
        self.elements = a["object_elements"].tolist()
        self.springs = a["object_springs"].tolist()
        sel = a["pair_step"] == step
        self.pairs = list(zip(a["pair_a"][sel].tolist(), a["pair_b"][sel].tolist(), strict=True))
        self.contacts = dict(zip(self.pairs, a["pair_contacts"][sel].tolist(), strict=True))
        self.groups = self._groups(a, step)
        self.kernels = self._kernels(a, step)
        self.step = step
        self.trace = trace
        self.b = GraphBuilder()
        self._idx: dict[tuple, int] = {}
        # The kernel (kind, owner) each submitted task takes its size and
        # work from: what a template refills.
        self._sources: dict[tuple, int] = {}
        self._src: list[int] = []
        self.touching: dict[int, list[tuple[int, int]]] = {}

    @staticmethod
    def _groups(a, step):
        rows = np.flatnonzero(a["group_step"] == step)
        groups = []
        for r in rows:
            members = sorted(a["member_object"][a["member_group"] == r].tolist())
            groups.append((int(r), members, int(a["group_iterations"][r])))
        return groups

    def _kernels(self, a, step):
        """(kind, owner) -> (size, (flops, bytes_read, bytes_written)); owner is
        an object id or an (a, b) pair."""
        sel = np.flatnonzero(a["kernel_step"] == step)
        out = {}
        cols = [a[f"kernel_{c}"][sel].tolist() for c in
                ("kind", "object", "pair_a", "pair_b", "size", "flops", "bytes_read",
                 "bytes_written")]
        for kind, obj, pa, pb, size, fl, br, bw in zip(*cols, strict=True):
            owner = obj if obj >= 0 else (pa, pb)
            out[(self.kinds[kind], owner)] = (size, (fl, br, bw))
        return out

    # -- data ---------------------------------------------------------------
    # Data are declared on first use, so their indices follow submission
    # order; the memo keys are tuples because formatting a name per access
    # would dominate the build.
    def _datum(self, key, name_of, nbytes: int, initial: bool, scalar: bool = False,
               fresh: bool = False) -> int:
        d = self._idx.get(key)
        if d is None:
            d = self._idx[key] = self.b.data(name_of(), nbytes, initial, scalar, fresh)
        return d

    def vec(self, o: int, name: str, initial: bool = False) -> int:
        return self._datum((o, name), lambda: f"obj{o}.{name}", self.particles[o] * 3 * WORD,
                           initial)

    def scalar(self, owner: str, name: str) -> int:
        # A reduction partial lives on the host, as in SOFA: cg_dot's readback
        # (in its GPU time) brings it there, and alpha / beta reach kernels as
        # launch arguments, so the coherence layer never copies it.
        return self._datum((owner, name), lambda: f"{owner}.{name}", WORD, False, scalar=True)

    def task(self, kind: str, owner, data: list[int], modes: list[int], part: int,
             label: str) -> None:
        """Submit one task; ``modes`` are access codes (1 read, 2 write, 3 read-write)."""
        size, work = self.kernels.get((kind, owner), (self._default_size(kind, owner), None))
        self.b.task_codes(kind, int(size), data, modes, part, label, work)
        self._src.append(self._sources.setdefault((kind, owner), len(self._sources)))

    def _default_size(self, kind: str, owner) -> int:
        if isinstance(owner, tuple):
            return self.contacts.get(owner, 0)
        if kind.startswith("fem"):
            return self.elements[owner]
        if kind.startswith("spring"):
            return self.springs[owner]
        return self.particles[owner]

    # -- graph --------------------------------------------------------------
    def build(self, cache: GraphCache | None = None) -> TaskGraph:
        owned: dict[int, list[tuple[int, int]]] = {}
        for pa, pb in self.pairs:
            owned.setdefault(pa, []).append((pa, pb))
        for pa, pb in self.pairs:
            self.touching.setdefault(pa, []).append((pa, pb))
            if pb != pa:
                self.touching.setdefault(pb, []).append((pa, pb))
        meta = dict(step=self.step, pairs=tuple(self.pairs),
                    structure_key=(len(self.particles), tuple(self.pairs)))
        if cache is None:
            for g, members, iters in self.groups:
                self._group(g, members, iters, owned)
            self.b.meta.update(meta)
            return self.b.build()
        cache = cache.for_trace(self.trace)
        if cache.reuse_structure:
            subs = [(g, self._reused(cache.structures, g, members, iters, owned))
                    for g, members, iters in self.groups]
            return concat_graphs(subs, meta)
        known = cache.groups
        by_owner: dict = {}
        for (kind, owner), row in self.kernels.items():
            by_owner.setdefault(owner, []).append((kind, row))
        subs = []
        for g, members, iters in self.groups:
            member_set = set(members)
            gpairs = [p for p in self.pairs if p[0] in member_set]
            key = (tuple(members), iters, tuple((p, self.contacts[p]) for p in gpairs),
                   tuple(tuple(by_owner.get(x, ())) for x in (*members, *gpairs)))
            sub = known.get(key)
            if sub is None:
                sub = known[key] = self._built(g, members, iters, owned)
            subs.append((g, sub))
        return concat_graphs(subs, meta)

    def _built(self, g: int, members: list[int], iters: int, owned) -> TaskGraph:
        """The group's subgraph, submitted and inferred in full."""
        self.b, self._idx, self._sources, self._src = GraphBuilder(), {}, {}, []
        self._group(g, members, iters, owned)
        return self.b.build()

    def _reused(self, known: dict, g: int, members: list[int], iters: int,
                owned) -> TaskGraph:
        """The group's subgraph from the template of its structure (built
        here the first time it occurs), refilled with this step's counts."""
        member_set = set(members)
        # Which pairs a member owns and touches, in step order, fixes every
        # access list; the objects' kinds and sizes are the trace's.
        key = (tuple(members), iters, tuple(p for p in self.pairs if p[0] in member_set),
               tuple(tuple(self.touching.get(o, ())) for o in members))
        tpl = known.get(key)
        if tpl is None:
            graph = self._built(g, members, iters, owned)
            pairs = [k[0] for k in self._idx if k[1] == "contacts" and isinstance(k[0], tuple)]
            known[key] = GroupTemplate(graph, list(self._sources),
                                   np.asarray(self._src, dtype=np.int64),
                                   np.asarray([self._idx[(p, "contacts")] for p in pairs],
                                              dtype=np.int64), pairs)
            return graph
        return self._refill(tpl)

    def _refill(self, tpl: GroupTemplate) -> TaskGraph:
        rows = [self.kernels.get(src, (self._default_size(*src), None)) for src in tpl.sources]
        size = np.asarray([int(z) for z, _ in rows], dtype=np.int64)[tpl.task_source]
        work = np.asarray([w if w is not None else (0, 0, 0) for _, w in rows],
                          dtype=np.int64).reshape(-1, 3)[tpl.task_source]
        nbytes = tpl.graph.data_nbytes.copy()
        contact_bytes = [self.contacts[p] * 6 * WORD for p in tpl.contact_pairs]
        for d, nb in zip(tpl.contact_data.tolist(), contact_bytes, strict=True):
            if nb < 0:  # what GraphBuilder.data refuses in a full build
                raise ScheduleError(f"data {tpl.graph.data_names[d]}: negative size {nb} bytes")
        nbytes[tpl.contact_data] = contact_bytes
        return dataclasses.replace(tpl.graph, size=size, work=work, data_nbytes=nbytes)

    def _group(self, g: int, members: list[int], iters: int, owned) -> None:
        split = len(members) > 1
        member_set = set(members)
        gpairs = [p for p in self.pairs if p[0] in member_set]
        phase = {o: -1 for o in members}
        current: dict[int, int] = {}

        def part(o: int, name: str) -> int:
            if split or o not in current:
                phase[o] += 1
                lab = f"obj{o}.{name}" if split else f"obj{o}"
                current[o] = self.b.partition(o, phase[o], lab, g)
            return current[o]

        rr = [self.scalar(f"obj{o}", "dot_rr") for o in members]
        pq = [self.scalar(f"obj{o}", "dot_pq") for o in members]
        pair_pq = [self.scalar(f"pair{a}-{b}", "dot_pq") for a, b in gpairs]
        partials = pq + pair_pq
        for o in members:
            self._setup(o, owned.get(o, []), part(o, "setup"))
        blocks: dict[int, tuple[range, range]] = {}
        for k in range(1, iters + 1):
            if k > 3:
                # From iteration 2 on, iteration k touches exactly the data of
                # iteration k - 2 (the search direction alternates between p0
                # and p1), so its tasks are a copy of those with new labels.
                self._repeat(*blocks[2 + k % 2], 2 + k % 2, k)
                for o in members:
                    phase[o] += 2 if split else 0
                continue
            t0, p0 = self.b.n_tasks, self.b.n_partitions
            for o in members:
                self._cg_a(o, k, owned.get(o, []), rr, part(o, f"cg{k}a"))
            for o in members:
                self._cg_b(o, k, partials, part(o, f"cg{k}b"))
            blocks[k] = range(t0, self.b.n_tasks), range(p0, self.b.n_partitions)
        for o in members:
            p = part(o, "final")
            self.task("state_update", o, [*rr, self.vec(o, "dv", True), self.state(o)],
                      [*[1] * len(rr), 1, 3], p, f"obj{o}.state_update")

    def _repeat(self, tasks: range, parts: range, j: int, k: int) -> None:
        """Iteration ``j``'s tasks and partitions again as iteration ``k``: every
        CG task label ends with its iteration, every CG partition label with
        the iteration and its half (``a`` / ``b``)."""
        cut, new = len(str(j)), str(k)
        self._src.extend(self._src[tasks.start:tasks.stop])
        self.b.repeat(tasks, parts, lambda lab: lab[:-cut] + new,
                      lambda lab: lab[:-cut - 1] + new + lab[-1], 2 * (k - j))

    def state(self, o: int) -> int:
        return self._datum((o, "state"), lambda: f"obj{o}.state", 2 * self.particles[o] * 3 * WORD,
                           True)

    def mesh(self, o: int) -> int:
        topo = (self.elements[o] * 4 if self.obj_kind[o] == "fem" else self.springs[o] * 3)
        return self._datum((o, "mesh"), lambda: f"obj{o}.mesh",
                           topo * WORD + self.particles[o] * 3 * WORD, True)

    def stiffness(self, o: int) -> int:
        n = self.elements[o] if self.obj_kind[o] == "fem" else self.springs[o]
        return self._datum((o, "stiffness"), lambda: f"obj{o}.stiffness", n * 9 * WORD, False)

    def pair_data(self, pair, name: str, o: int) -> int:
        return self._datum((pair, name), lambda: f"pair{pair[0]}-{pair[1]}.{name}",
                           self.particles[o] * 3 * WORD, False)

    def contacts_of(self, pair) -> int:
        # Fresh from collision detection every step, in host memory (§6.1): a
        # copy left on a GPU by the previous step is stale.
        return self._datum((pair, "contacts"), lambda: f"pair{pair[0]}-{pair[1]}.contacts",
                           self.contacts[pair] * 6 * WORD, True, fresh=True)

    def _setup(self, o: int, owned, p: int) -> None:
        for pair in owned:
            a, b = pair
            c = self.contacts_of(pair)
            lab = f"pair{a}-{b}"
            self.task("contact_forces", pair, [
                c, self.state(a), self.state(b), self.pair_data(pair, "fa", a),
                self.pair_data(pair, "fb", b)], [1, 1, 1, 2, 2], p, f"{lab}.contact_forces")
            self.task("contact_stiffness_product", pair, [
                c, self.vec(a, "dv", True), self.vec(b, "dv", True),
                self.pair_data(pair, "qa", a), self.pair_data(pair, "qb", b)], [1, 1, 1, 2, 2],
                p, f"{lab}.contact_stiffness_product.0")
        mesh, st, force = self.mesh(o), self.stiffness(o), self.vec(o, "force")
        if self.obj_kind[o] == "fem":
            self.task("fem_rotations", o, [mesh, self.state(o), st], [1, 1, 2], p,
                      f"obj{o}.fem_rotations")
            self.task("fem_internal_forces", o, [mesh, self.state(o), st, force], [1, 1, 1, 2],
                      p, f"obj{o}.fem_internal_forces")
            prod = "fem_stiffness_product"
        else:
            self.task("spring_forces", o, [mesh, self.state(o), st, force], [1, 1, 2, 2], p,
                      f"obj{o}.spring_forces")
            prod = "spring_stiffness_product"
        touching = self.touching.get(o, [])
        contrib = [self.pair_data(q, "fa" if q[0] == o else "fb", o) for q in touching]
        rhs = self.vec(o, "rhs")
        self.task("build_rhs", o, [self.state(o), force, *contrib, rhs],
                  [1, 1, *[1] * len(contrib), 2], p, f"obj{o}.build_rhs")
        dv, r = self.vec(o, "dv", True), self.vec(o, "r")
        self.task(prod, o, [mesh, st, dv, rhs, r], [1, 1, 1, 1, 2], p, f"obj{o}.{prod}.0")
        qc = [self.pair_data(q, "qa" if q[0] == o else "qb", o) for q in touching]
        self.task("cg_dot", o, [*qc, r, self.scalar(f"obj{o}", "dot_rr")],
                  [*[1] * len(qc), 3, 2], p, f"obj{o}.cg_dot.rr0")

    def _cg_a(self, o: int, k: int, owned, rr, p: int) -> None:
        prod = "fem_stiffness_product" if self.obj_kind[o] == "fem" else "spring_stiffness_product"
        r, q = self.vec(o, "r"), self.vec(o, "q")
        prev = [self.vec(o, f"p{(k - 1) % 2}")] if k > 1 else []
        pk = self.vec(o, f"p{k % 2}")
        self.task(prod, o, [*rr, self.mesh(o), self.stiffness(o), r, *prev, pk, q],
                  [*[1] * (len(rr) + 3 + len(prev)), 2, 2], p, f"obj{o}.{prod}.{k}")
        for pair in owned:
            a, b = pair
            prevs = ([self.vec(a, f"p{(k - 1) % 2}"), self.vec(b, f"p{(k - 1) % 2}")]
                     if k > 1 else [])
            self.task("contact_stiffness_product", pair, [
                *rr, self.contacts_of(pair), self.vec(a, "r"), self.vec(b, "r"), *prevs,
                self.pair_data(pair, "qa", a), self.pair_data(pair, "qb", b),
                self.scalar(f"pair{a}-{b}", "dot_pq")],
                [*[1] * (len(rr) + 3 + len(prevs)), 2, 2, 2], p,
                f"pair{a}-{b}.contact_stiffness_product.{k}")
        self.task("cg_dot", o, [pk, q, self.scalar(f"obj{o}", "dot_pq")], [1, 1, 2], p,
                  f"obj{o}.cg_dot.pq{k}")

    def _cg_b(self, o: int, k: int, partials, p: int) -> None:
        r = self.vec(o, "r")
        qc = [self.pair_data(q, "qa" if q[0] == o else "qb", o)
              for q in self.touching.get(o, [])]
        self.task("cg_vector_ops", o, [
            *partials, self.vec(o, f"p{k % 2}"), self.vec(o, "q"), *qc, self.vec(o, "dv", True),
            r], [*[1] * (len(partials) + 2 + len(qc)), 3, 3], p, f"obj{o}.cg_vector_ops.{k}")
        self.task("cg_dot", o, [r, self.scalar(f"obj{o}", "dot_rr")], [1, 2], p,
                  f"obj{o}.cg_dot.rr{k}")
