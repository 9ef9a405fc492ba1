"""run.json's headline numbers and the speedup against a reference run,
from schedules computed by hand."""

from __future__ import annotations

import numpy as np
import pytest
from test_runtime_engine import fork_join
from test_runtime_helpers import TableCosts

from simsched.experiments.results import speedup, summarize
from simsched.policies.static import StaticPolicy
from simsched.runtime.engine import Engine
from simsched.runtime.machine import Machine


def test_summary_of_two_fork_join_iterations_on_two_cpus():
    # cpu0 runs A (1 s), B (2 s), D (1 s); cpu1 runs C (3 s): makespan 5 s,
    # busy 4 + 3 = 7 of 2 x 5 PU-seconds
    engine = Engine(Machine("m", 2, 0), StaticPolicy(partitions={0: 0, 1: 0, 2: 1, 3: 0}),
                    TableCosts({"k": 1.0}), np.random.default_rng(0))
    result = engine.run([fork_join(), fork_join()])
    s = summarize(result)
    assert s["iterations"] == 2
    assert (s["makespan_mean_s"], s["makespan_min_s"], s["makespan_max_s"],
            s["makespan_total_s"]) == (5.0, 5.0, 5.0, 10.0)
    assert s["critical_path_mean_s"] == 5.0 and s["area_bound_mean_s"] == 3.5
    assert s["busy_fraction"] == pytest.approx(0.7)
    assert (s["transfers"], s["bytes_moved"], s["steals_tried"], s["steals_ok"],
            s["steal_bytes"]) == (0, 0, 0, 0, 0)


def test_speedup_pairs_iterations_and_averages_both_ways():
    sp = speedup(np.array([10.0, 5.0, 7.0]), np.array([5.0, 5.0]))
    # both over the 2 paired steps (the reference's third is other physics):
    # of the means 7.5 over 5; per iteration 2 and 1
    assert sp == {"speedup_of_means": pytest.approx(1.5), "speedup_mean": 1.5,
                  "speedup_min": 1.0, "speedup_max": 2.0, "paired_iterations": 2}
