//! The decision rules of the claims, each with the case that made it.

use super::*;
use crate::spec::MetricSpec;

fn check(part: &str, outcome: CheckOutcome) -> CheckResult {
    CheckResult {
        part: part.into(),
        decides: true,
        test: Test::Greater,
        outcome,
        a: None,
        b: None,
        diff: None,
        poi: None,
        trend: Vec::new(),
        ours: String::new(),
        basis: Vec::new(),
    }
}

#[test]
fn value_and_close_tests_decide_on_the_interval() {
    let e = Estimate {
        point: 0.5,
        lo: 0.3,
        hi: 0.7,
    };
    // The point in the band but not the interval: inconclusive (it was "holds").
    assert_eq!(band_outcome(&e, 0.4, 0.6), CheckOutcome::Inconclusive);
    assert_eq!(band_outcome(&e, 0.2, 0.8), CheckOutcome::Holds);
    // The interval overlaps the band, the point does not: fails (it was "inconclusive").
    assert_eq!(band_outcome(&e, 0.6, 0.9), CheckOutcome::Fails);
    assert_eq!(band_outcome(&e, 0.8, 0.9), CheckOutcome::Fails);
}

#[test]
fn verdicts_follow_the_checks() {
    use CheckOutcome::*;
    assert_eq!(
        verdict_of(&[check("x", Holds), check("y", Holds)]),
        Verdict::Reproduced
    );
    assert_eq!(verdict_of(&[check("x", Fails)]), Verdict::NotReproduced);
    assert_eq!(
        verdict_of(&[check("x", Holds), check("y", Fails)]),
        Verdict::Partly("x holds; y fails".into())
    );
    assert_eq!(
        verdict_of(&[check("x", Inconclusive)]),
        Verdict::Partly("x direction only, not significant at 95 %".into())
    );
    assert!(matches!(
        verdict_of(&[check("x", NoData)]),
        Verdict::NotComparable(_)
    ));
    assert_eq!(
        verdict_of(&[check("x", OneRun), check("y", Fails)]).label(),
        "partly"
    );
    // One check fails and the other has no data: nothing holds.
    assert_eq!(
        verdict_of(&[check("x", Fails), check("y", NoData)]),
        Verdict::NotReproduced
    );
    // A check shown beside (another reading) does not move the verdict either way.
    let beside = |outcome| CheckResult {
        decides: false,
        ..check("other reading", outcome)
    };
    assert_eq!(
        verdict_of(&[check("x", Holds), beside(Fails)]),
        Verdict::Reproduced
    );
    assert_eq!(
        verdict_of(&[check("x", Fails), beside(Holds)]),
        Verdict::NotReproduced
    );
    assert!(matches!(
        verdict_of(&[beside(Holds)]),
        Verdict::NotComparable(_)
    ));
}

fn metric(stat: Stat) -> MetricSpec {
    MetricSpec {
        stage: toml::Spanned::new(0..0, "pt".into()),
        file: None,
        column: toml::Spanned::new(0..0, "speed_m_s".into()),
        only: None,
        rows: None,
        stat,
        learned: None,
        reach: None,
        scale: None,
        offset: None,
    }
}

fn spec(test: Check, moving: Option<f64>) -> CheckSpec {
    CheckSpec {
        part: None,
        decides: true,
        a: metric(Stat::Mean),
        test,
        moving,
    }
}

fn point_group(v: f64, n: usize, excluded: Excluded) -> Group {
    Group {
        est: Estimate {
            point: v,
            lo: v,
            hi: v,
        },
        n,
        min: v,
        max: v,
        iqm: v,
        distinct: 1,
        dropped: 0,
        single_run: false,
        excluded,
    }
}

/// The case that changed (issue 39): post-training agents frozen from their first
/// episodes "converged" at episodes 16-32 on a plateau reached from a flat start. Such a
/// run did not rise; MFRL's climb from about -1600 to 70 did; a noisy run that ends where
/// it started did not; too short a run is not decided.
#[test]
fn only_runs_whose_returns_rose_learned() {
    let wobble = |k: usize| if k.is_multiple_of(2) { 1.5 } else { -1.5 };
    let frozen: Vec<f64> = (0..400).map(|k| 5.0 + wobble(k)).collect();
    assert!(!rose(&frozen));
    let climb: Vec<f64> = (0..600)
        .map(|k| -1600.0 + 1670.0 * (k as f64 / 150.0).min(1.0) + 10.0 * wobble(k))
        .collect();
    assert!(rose(&climb));
    // A small rise well inside the noise of the two windows: not learned.
    let noisy: Vec<f64> = (0..100)
        .map(|k| 0.01 * k as f64 + 30.0 * wobble(k))
        .collect();
    assert!(!rose(&noisy));
    assert!(!rose(&climb[..19]));
    assert!(!rose(&[f64::NAN; 40]));
}

/// Every agent of `a` never learned: the check fails (it was "no data", and before the
/// guard the frozen agents' plateaus made it hold); none of `b` did while some of `a`
/// did: `a` converges first.
#[test]
fn a_side_that_never_learned_fails_and_b_that_never_did_comes_last() {
    let never = Excluded {
        count: 9,
        of: 9,
        why: "never learned",
    };
    let less = spec(
        Check::Less {
            b: metric(Stat::Mean),
        },
        None,
    );
    let mut r = check("a < b", CheckOutcome::NoData);
    guarded_out(&less, never, Some(Excluded::default()), &mut r);
    assert_eq!(r.outcome, CheckOutcome::Fails);
    assert_eq!(r.ours, "none of 9 agents: never learned");

    let some = Excluded {
        count: 5,
        of: 9,
        why: "never learned",
    };
    let mut r = check("a < b", CheckOutcome::NoData);
    r.a = Some(point_group(150.0, 4, some));
    guarded_out(&less, some, Some(never), &mut r);
    assert_eq!(r.outcome, CheckOutcome::Holds);
    let greater = spec(
        Check::Greater {
            b: metric(Stat::Mean),
        },
        None,
    );
    guarded_out(&greater, some, Some(never), &mut r);
    assert_eq!(r.outcome, CheckOutcome::Fails);
    // What it rests on: 4 of 9 agents, named in the verdict line.
    assert_eq!(
        basis_of(r.a.as_ref().unwrap(), Stat::Mean, Test::Less, Side::A),
        ["4 of 9 agents (5 never learned)"]
    );
}

/// The case that changed: `pt_faster_than_expert` was "reproduced" on the single fastest of
/// 9 agents without saying so; its verdict line now names the maximum.
#[test]
fn a_verdict_on_a_maximum_says_best_of_n() {
    let g = point_group(0.128, 9, Excluded::default());
    assert_eq!(
        basis_of(&g, Stat::Max, Test::Greater, Side::A),
        ["the best of 9"]
    );
    assert!(basis_of(&g, Stat::Mean, Test::Greater, Side::A).is_empty());
    // A maximum error below a bound holds for every one of them: no qualifier.
    assert!(basis_of(&g, Stat::Max, Test::Below, Side::A).is_empty());
    assert!(basis_of(&g, Stat::Max, Test::Greater, Side::B).is_empty());
    let mut c = check("a > b", CheckOutcome::Holds);
    c.basis = basis_of(&g, Stat::Max, Test::Greater, Side::A);
    let claim = ClaimResult {
        experiment: "gait_training".into(),
        spec: ClaimSpec {
            id: crate::input::value::Name("pt_faster_than_expert".into()),
            says: String::new(),
            at: String::new(),
            paper: String::new(),
            not_comparable: None,
            checks: Vec::new(),
        },
        checks: vec![c],
        verdict: Verdict::Reproduced,
    };
    assert_eq!(claim.verdict_line(), "**reproduced** (on the best of 9)");
    assert_eq!(claim.rests_on(), "the best of 9");
    assert!(!claim.rests_on().contains(','));
}

/// The case that changed: `reality_gap` was "reproduced" on 0.02 vs 0.002 m/s, agents that
/// barely move on either side. With `moving = 0.045` (half the expert trot's speed) the
/// check is not comparable, and so is a claim made only of such checks; one side walking
/// is decided as before.
#[test]
fn agents_that_stand_on_both_sides_are_not_comparable() {
    let greater = spec(
        Check::Greater {
            b: metric(Stat::Mean),
        },
        Some(0.045),
    );
    let mut r = check("sim > real", CheckOutcome::Holds);
    r.a = Some(point_group(0.02, 3, Excluded::default()));
    r.b = Some(point_group(0.002, 3, Excluded::default()));
    stands(&greater, 0.045, &mut r);
    assert_eq!(r.outcome, CheckOutcome::Stands);
    assert!(matches!(
        verdict_of(&[r.clone()]),
        Verdict::NotComparable(_)
    ));
    assert_eq!(
        verdict_of(&[r.clone(), check("y", CheckOutcome::Holds)]),
        Verdict::Partly("y holds; sim > real not comparable (the agents stand)".into())
    );
    let mut walking = check("sim > real", CheckOutcome::Holds);
    walking.a = Some(point_group(0.19, 3, Excluded::default()));
    walking.b = Some(point_group(0.002, 3, Excluded::default()));
    stands(&greater, 0.045, &mut walking);
    assert_eq!(walking.outcome, CheckOutcome::Holds);
}

#[test]
fn order_keys_sort_like_the_numbers() {
    let xs = [-2.5, -0.0, 0.0, 1e-300, 0.05, 1.0, 2500.0];
    for w in xs.windows(2) {
        assert!(order_key(w[0]) <= order_key(w[1]), "{w:?}");
    }
}
