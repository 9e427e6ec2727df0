"""Report wording that its own numbers must not contradict (issue 27, Build 4/6): no 'X → X' change."""
from __future__ import annotations

import math

from cobot_observer.diagnosis.report import change_text, explained_shares, shares_table, tolerated_rise_text


def test_a_change_is_shown_with_the_digits_it_needs_or_said_to_be_none():
    assert change_text(2.4, 1.1) == "2.4 → 1.1 N·m"
    assert change_text(21.1, 2.25) == "21.1 → 2.25 N·m"
    # rounded to 3 digits both read 2.25: as many digits as show the rise
    assert change_text(2.2512, 2.2534) == "2.251 → 2.253 N·m"
    assert change_text(2.25001, 2.25004) == "2.25001 → 2.25004 N·m"
    # no visible change even at 6 digits: say so
    assert change_text(2.25, 2.25 + 1e-9) == "unchanged at 2.25 N·m"
    assert change_text(0.5, 0.5, "") == "unchanged at 0.5"
    assert change_text(math.nan, 1.0) == "n/a → 1 N·m"
    for a, b in ((2.2512, 2.2534), (1.00049, 1.00051), (3.14159, 3.14160)):
        left, right = change_text(a, b).removesuffix(" N·m").split(" → ")
        assert left != right and float(left) < float(right)


def test_a_tolerated_rise_never_reads_x_to_x():
    line = tolerated_rise_text({"joint": "wrist_2_joint", "without": 2.2512, "with": 2.2534,
                                "tolerance": 0.01})
    assert ("held-out RMSE rises with it, 2.251 → 2.253 N·m: by less than the rule's tolerance 0.01 N·m"
            in line), line
    same = tolerated_rise_text({"joint": "j1", "without": 2.25, "with": 2.25 + 1e-12, "tolerance": 0.01})
    assert "held-out RMSE is unchanged at 2.25 N·m with it" in same and "→" not in same


def test_the_report_states_the_total_each_joint_s_accepted_effects_explain():
    """Issue 27 (4): per-finding shares that add to 5 % on a joint whose residual power fell 99 % came without
    a total; the report states both, and says why they differ."""
    def finding(joint, share):
        return {"where": {"joint": joint}, "explained_fraction": share}
    result = {"joints": ["j1", "j2"], "rmse_before": {"j1": 10.0, "j2": 1.0}, "rmse_after": {"j1": 1.0, "j2": 1.0},
              "findings": [finding("j1", 0.03), finding("j1", 0.02)]}
    x = explained_shares(result)
    assert math.isclose(x["j1"]["total"], 0.99) and math.isclose(x["j1"]["sum_of_findings"], 0.05)
    assert x["j1"]["findings"] == 2 and x["j2"]["total"] == 0.0 and x["j2"]["findings"] == 0
    md = "\n".join(shares_table(result))
    assert "| j1 | 99% | 5% | 2 |" in md and "| j2 | 0% | 0% | 0 |" in md
    assert "need not add up to the total" in md
