"""Every policy on random scenes and machines: the schedule is valid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_policy_helpers import AffineCosts, check_iteration, gtx295_like, scene_graph
from test_runtime_helpers import replay_check

from simsched.errors import ConfigError, SimschedError
from simsched.policies import POLICIES, make_policy
from simsched.runtime.engine import Engine

OURS = sorted(n for n in POLICIES if n not in ("static_given", "greedy"))


@st.composite
def scenes(draw):
    n = draw(st.integers(1, 9))
    particles = draw(st.lists(st.integers(100, 3000), min_size=n, max_size=n))
    all_pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    steps = draw(st.integers(1, 3))
    contacts = [draw(st.lists(st.sampled_from(all_pairs), max_size=4, unique=True))
                if all_pairs else [] for _ in range(steps)]
    return particles, contacts, draw(st.integers(1, 3))


@st.composite
def machines(draw):
    """GTX 295-like machines, and with GPUs also the two runtime features the
    paper's machines differ in: exclusive GPU contexts (§4.2) and, as on the
    what-if H100 machine, peer-to-peer copies between GPUs."""
    kind = draw(st.sampled_from(["cpu", "gpu", "mixed"]))
    n_cpus = 0 if kind == "gpu" else draw(st.integers(1, 4))
    n_gpus = 0 if kind == "cpu" else draw(st.integers(1, 8))
    m = gtx295_like(n_cpus, n_gpus)
    feature = draw(st.sampled_from(["none", "contexts", "p2p"])) if n_gpus else "none"
    if feature == "contexts":  # (the model has no peer copies under exclusive contexts)
        m = dataclasses.replace(m, exclusive_contexts=True)
    elif feature == "p2p" and n_gpus > 1:
        m = dataclasses.replace(m, peer_to_peer=True, p2p_bandwidth_Bps=20e9,
                                p2p_latency_s=5e-6)
    return m


def run(policy: str, machine, graphs, seed: int, **options):
    eng = Engine(machine, make_policy(policy, **options), AffineCosts(),
                 np.random.default_rng(seed))
    return [eng.run_iteration(g) for g in graphs], eng


@pytest.mark.parametrize("policy", OURS)
@settings(max_examples=12, deadline=None)
@given(scene=scenes(), machine=machines(), seed=st.integers(0, 2**16))
# Round-robin copies a dot product out the moment its producer ends; the copy's
# recorded start (its end less latency and bytes) had rounded one ulp before
# that end, which the replay read as a copy from a stale node.
@example(scene=([100, 100, 100, 100, 2460, 100, 100, 100], [[(4, 5)]], 2),
         machine=gtx295_like(2, 4), seed=0)
def test_schedule_is_valid_and_reproducible(policy, scene, machine, seed):
    particles, contacts, iters = scene
    graphs = [scene_graph(particles, c, iters, step=k) for k, c in enumerate(contacts)]
    options = {"warmup_iterations": 1} if "priority" in policy else {}
    results, eng = run(policy, machine, graphs, seed, **options)
    replay_check(results[0], machine, graphs[0])  # data validity from a cold start
    for res, g in zip(results, graphs, strict=True):
        check_iteration(res, g, machine)
    again, eng2 = run(policy, machine, graphs, seed, **options)
    for a, b in zip(results, again, strict=True):
        assert a.task_pu.tolist() == b.task_pu.tolist()
        assert a.task_start_s.tolist() == b.task_start_s.tolist()
    assert eng.log.to_rows() == eng2.log.to_rows()


def test_unknown_policy_lists_the_known_ones():
    with pytest.raises(ConfigError) as err:
        make_policy("stealing", source="scene.toml")
    msg = str(err.value)
    assert msg.startswith("scene.toml: policy: unknown policy 'stealing'")
    for name in OURS:
        assert name in msg


@pytest.mark.parametrize("policy", OURS)
def test_unknown_option_is_one_line(policy):
    with pytest.raises(SimschedError, match="unknown policy option") as err:
        make_policy(policy, no_such_option=1)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "options, key",
    [
        pytest.param({"warmup_iterations": 0}, "warmup_iterations", id="no warm-up"),
        pytest.param({"warmup_iterations": "two"}, "warmup_iterations", id="not a number"),
        pytest.param({"threshold_step": 1.0}, "threshold_step", id="step that does not move"),
    ],
)
def test_bad_priority_options(options, key):
    with pytest.raises(ConfigError, match=key):
        make_policy("priority_stealing", **options)


def test_warmup_longer_than_the_run_is_refused():
    pol = make_policy("priority_stealing", warmup_iterations=5)
    Engine(gtx295_like(2, 2), pol, AffineCosts(), np.random.default_rng(0))
    with pytest.raises(ConfigError, match="warmup_iterations: warm-up of 5 iterations"):
        pol.check_run(5)
    pol.check_run(6)


def test_priority_on_one_kind_of_pu_runs_and_says_so():
    results, eng = run("priority_stealing", gtx295_like(0, 4),
                       [scene_graph([500, 3000] * 4, step=k) for k in range(3)], 0)
    notes = [d.reason for d in eng.log.story(kind="note")]
    assert any("nothing to separate" in r for r in notes)
    assert eng.log.count("threshold") == 0
    assert all(r.makespan_s > 0 for r in results)


class _Probe:
    """Mixed into a policy: asks view.queue / view.ready of every PU and the
    pool in every callback (where the engine's answer must be its definition)."""

    def _ask(self):
        view = getattr(self, "view", None)
        if view is not None:
            for pu in [p.id for p in self.pus] + [-1, 99]:  # 99: no such PU
                view.queue(pu)
                view.ready(pu)

    def graph_changed(self, view):
        self.view = view
        self._ask()
        return super().graph_changed(view)

    def start_iteration(self, view):
        self.view = view
        self._ask()
        return super().start_iteration(view)

    def on_ready(self, partition, now):
        self._ask()
        return super().on_ready(partition, now)

    def partition_started(self, pu, partition, now):
        self._ask()
        return super().partition_started(pu, partition, now)

    def partition_finished(self, pu, partition, now, duration_s):
        self._ask()
        return super().partition_finished(pu, partition, now, duration_s)

    def choose_steal(self, thief, victim, ready, now):
        self._ask()
        return super().choose_steal(thief, victim, ready, now)


@pytest.mark.parametrize("policy", ["work_stealing", "dmda", "heteroprio", "greedy",
                                    "priority_stealing", "round_robin"])
def test_queue_and_ready_are_their_definition_in_every_callback(policy, monkeypatch):
    """view.queue(pu): the waiting partitions ``pu`` owns, in queue order;
    view.ready(pu): those whose inputs are all produced -- checked against a
    scan of every partition on each question, for the engine's policies and
    for each one asking in every callback."""
    from simsched.runtime import engine as engine_module

    real = engine_module._Iteration._queue
    asked = []

    def checked(self, pu, ready_only):
        got = real(self, pu, ready_only)
        want = [p for _, p in sorted(
            (self.pos[p], p) for p in range(len(self.status))
            if self.owner[p] == pu and self.status[p] == engine_module.WAITING
            and (not ready_only or self.remaining[p] == 0))]
        assert got == want, (pu, ready_only)
        asked.append(bool(got))
        return got

    monkeypatch.setattr(engine_module._Iteration, "_queue", checked)
    rng = np.random.default_rng(5)
    graphs = [scene_graph(rng.integers(100, 3000, 6).tolist(), c, 2, step=k)
              for k, c in enumerate([[(0, 1), (2, 3)], [(0, 1), (1, 2), (4, 5)]])]
    options = {"warmup_iterations": 1} if "priority" in policy else {}
    for machine in (gtx295_like(2, 3), gtx295_like(0, 2)):
        for probing in (False, True):
            pol = make_policy(policy, **options)
            if probing:
                pol.__class__ = type("Probing", (_Probe, type(pol)), {})
            eng = Engine(machine, pol, AffineCosts(), np.random.default_rng(1))
            for g in graphs:
                eng.run_iteration(g)
    assert any(asked)  # non-empty answers were checked too
