//! SAC learns the point-mass task within a small budget, bit-identically, and its saved state
//! restores exactly.

use super::point_mass::{DistanceReward, PointMass};
use super::replay::Replay;
use super::sac::{Sac, SacConfig};
use super::train::{steps_to_threshold, train, TrainConfig};
use crate::nn::actor_critic::Widths;

/// The test budget: the paper's structure at a quarter of its widths, batch 64, a start
/// temperature of 0.2 (the task's rewards are of order 1 per step), so that seed 7 learns in
/// 30 episodes. (`experiments/sac_point_mass.toml` starts at α = 1: with 0.2 one of its three
/// seeds collapsed to a state-independent action and stalled at −55.)
fn config() -> (SacConfig, TrainConfig) {
    let sac = SacConfig {
        gamma: 0.96,
        tau: 0.01,
        lr_critic: 2e-3,
        lr_actor: 1e-3,
        lr_alpha: 1e-3,
        batch: 64,
        replay_capacity: 16384,
        policy_every: 1,
        l2_critic: 0.0,
        l2_actor: 0.0,
        initial_alpha: 0.2,
        widths: Widths {
            critic_obs: [64, 64],
            critic_act: 64,
            critic_head: 32,
            actor_body: [64, 64],
            actor_branch: 32,
        },
        ..SacConfig::default()
    };
    let train = TrainConfig {
        episodes: 30,
        max_steps: 100,
        warmup_steps: 500,
        updates_per_step: 1,
        eval_every: 2,
        eval_episodes: 1,
        append_last_action: false,
        expert_steps: 0,
        eval_speed_from: 0,
    };
    (sac, train)
}

/// Return of the point mass that never moves: Σ_{k=1}^{100} 1 = −100. A policy that reaches
/// the target and holds it scores about −20 (the optimum, pushing full force until it must brake,
/// is near −19). The threshold asks for clearly purposeful control.
const THRESHOLD: f64 = -35.0;

/// Trains `agent` on the point mass (target 1 m) with the distance reward.
fn train_point_mass(
    agent: &mut Sac,
    replay: &mut Replay,
    cfg: &TrainConfig,
    seed: u64,
) -> Vec<super::train::EpisodeRecord> {
    let mut env = PointMass::new(1.0);
    let learner = super::train::Learner {
        env: &mut env,
        reward: &mut DistanceReward,
        agent,
        replay,
    };
    train(
        learner,
        cfg,
        seed,
        &mut |_| {},
        None,
        None,
        &mut super::train::LoopTimes::default(),
    )
    .expect("the point mass does not diverge")
}

fn run() -> (Vec<super::train::EpisodeRecord>, Sac) {
    let (sac_cfg, train_cfg) = config();
    let mut agent = Sac::new(2, 1, sac_cfg, 7);
    let mut replay = Replay::new(sac_cfg.replay_capacity, 2, 1);
    let records = train_point_mass(&mut agent, &mut replay, &train_cfg, 7);
    (records, agent)
}

#[test]
fn sac_learns_the_point_mass_task_bit_identically() {
    let (records, mut agent) = run();
    for r in &records {
        eprintln!(
            "episode {:2} return {:8.2} eval {:8.2} alpha {:.3} entropy {:.3} steps {}",
            r.episode, r.episode_return, r.eval_return, r.alpha, r.entropy, r.env_steps
        );
    }
    let steps = steps_to_threshold(&records, THRESHOLD);
    assert!(steps.is_some(), "never reached {THRESHOLD}");
    let last = records
        .iter()
        .rev()
        .find(|r| !r.eval_return.is_nan())
        .unwrap();
    assert!(
        last.eval_return >= THRESHOLD,
        "final evaluation {}",
        last.eval_return
    );

    let (again, mut agent2) = run();
    assert!(
        agent.weight_bits() == agent2.weight_bits(),
        "final weights differ"
    );
    let returns = |r: &[super::train::EpisodeRecord]| -> Vec<u64> {
        r.iter().map(|e| e.episode_return.to_bits()).collect()
    };
    assert_eq!(returns(&records), returns(&again));
}

#[test]
fn a_saved_agent_restores_exactly() {
    let (sac_cfg, mut train_cfg) = config();
    train_cfg.episodes = 6;
    train_cfg.warmup_steps = 200;
    let mut agent = Sac::new(2, 1, sac_cfg, 3);
    let mut replay = Replay::new(sac_cfg.replay_capacity, 2, 1);
    train_point_mass(&mut agent, &mut replay, &train_cfg, 3);
    let dir = std::env::temp_dir().join(format!("softq-agent-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    agent.save(&dir).unwrap();
    let mut loaded = Sac::load(&dir, 3).unwrap();
    assert!(
        loaded.weight_bits() == agent.weight_bits(),
        "restored weights differ"
    );
    // Continuing both from the same streams gives the same updates.
    agent.reseed(11);
    loaded.reseed(11);
    for _ in 0..5 {
        agent.update(&replay);
        loaded.update(&replay);
    }
    assert!(
        loaded.weight_bits() == agent.weight_bits(),
        "continued training differs"
    );

    // Post-training: the halved rates reach the optimisers of a loaded agent, not only its
    // config, and they change what an update does.
    let mut halved = sac_cfg;
    halved.lr_critic /= 2.0;
    halved.lr_actor /= 2.0;
    let mut post = Sac::load(&dir, 5).unwrap();
    let mut same = Sac::load(&dir, 5).unwrap();
    assert_eq!(post.learning_rates(), [1e-3, 2e-3, 1e-3]);
    post.set_config(halved);
    assert_eq!(post.learning_rates(), [5e-4, 1e-3, 1e-3]);
    post.update(&replay);
    same.update(&replay);
    assert!(
        post.weight_bits() != same.weight_bits(),
        "rates had no effect"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_first_previous_action_is_the_rest_action() {
    let (sac_cfg, mut train_cfg) = config();
    train_cfg.episodes = 1;
    train_cfg.max_steps = 3;
    train_cfg.warmup_steps = 10;
    train_cfg.append_last_action = true;
    let mut agent = Sac::new(3, 1, sac_cfg, 3);
    let mut replay = Replay::new(16, 3, 1);
    train_point_mass(&mut agent, &mut replay, &train_cfg, 3);
    // Observation (x − x*, v, previous action): the first is the rest action (zero force).
    assert_eq!(replay.obs[2], 0.5);
    // The next ones are the actions taken.
    assert_eq!(replay.obs[5], replay.act[0]);
}

#[test]
fn convergence_is_the_first_window_that_covers_the_fraction() {
    use super::train::episodes_to_convergence;
    // Windows of 2: means 0, 0, 5, 10, 10 (episodes 1..5); start 0, plateau 10, 90 % = 9:
    // first reached by the window ending at episode 4.
    let r = [0.0, 0.0, 0.0, 10.0, 10.0, 10.0];
    assert_eq!(episodes_to_convergence(&r, 2, 0.9), Some(4));
    // 50 %: the window (0, 10) ending at episode 3 has mean 5.
    assert_eq!(episodes_to_convergence(&r, 2, 0.5), Some(3));
    // Negative returns work the same way: −100 → −20.
    let r = [-100.0, -100.0, -60.0, -20.0, -20.0];
    assert_eq!(episodes_to_convergence(&r, 1, 0.9), Some(3));
    // No improvement, too short.
    assert_eq!(episodes_to_convergence(&[3.0, 2.0, 1.0], 1, 0.9), None);
    assert_eq!(episodes_to_convergence(&[3.0], 2, 0.9), None);
}

#[test]
fn the_plateau_test_tells_a_flat_end_from_a_rising_one() {
    use super::train::{plateau, PLATEAU_WINDOW};
    // Too short to say.
    assert_eq!(plateau(&[1.0; 49]), None);
    // An exact line: its slope, no spread; still rising, so not converged.
    let line: Vec<f64> = (0..100).map(|i| 2.0 * i as f64 + 1.0).collect();
    let p = plateau(&line).unwrap();
    assert!(
        (p.slope - 2.0).abs() < 1e-12 && p.half_width.abs() < 1e-9,
        "{p:?}"
    );
    assert!(!p.converged);
    // Rises over 40 episodes, then flat with a small deterministic wobble: converged.
    let wobble = |i: usize| ((i * 7919) % 13) as f64 / 13.0 - 0.5;
    let learned: Vec<f64> = (0..120).map(|i| (i.min(40) as f64) + wobble(i)).collect();
    let p = plateau(&learned).unwrap();
    assert!(p.slope.abs() < 0.02, "{p:?}");
    assert!(p.converged, "{p:?}");
    // Flat from the start: nothing learned, not converged.
    let flat: Vec<f64> = (0..120).map(wobble).collect();
    assert!(!plateau(&flat).unwrap().converged);
    // The interval by hand for y = ±1 alternating over the window: slope −25/Sxx with
    // Sxx = n(n² − 1)/12, residuals ≈ ±1.
    let alt: Vec<f64> = (0..PLATEAU_WINDOW)
        .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
        .collect();
    let p = plateau(&alt).unwrap();
    let n = PLATEAU_WINDOW as f64;
    let sxx = n * (n * n - 1.0) / 12.0;
    let b = -25.0 / sxx;
    let rss: f64 = alt
        .iter()
        .enumerate()
        .map(|(i, y)| (y - b * (i as f64 - (n - 1.0) / 2.0)).powi(2))
        .sum();
    let h = 2.010_634_757_624 * (rss / (n - 2.0) / sxx).sqrt();
    assert!(
        (p.slope - b).abs() < 1e-15 && (p.half_width - h).abs() < 1e-12,
        "{p:?}"
    );
}

#[test]
fn post_training_ablations_reset_what_they_name_and_nothing_else() {
    let (sac, _) = config();
    let mut trained = Sac::new(2, 1, sac, 3);
    let mut replay = Replay::new(256, 2, 1);
    for i in 0..128 {
        let x = i as f64 / 128.0;
        replay.push(&[x, -x], &[x], x - 0.5, &[x, x], false);
    }
    for _ in 0..20 {
        trained.update(&replay);
    }
    assert!(trained.alpha() < 1.0);
    // Fresh critics: those a new agent of the same seed starts with; the actor and α kept.
    let mut fresh = trained.clone();
    fresh.fresh_critics(11);
    let new = Sac::new(2, 1, sac, 11);
    assert_eq!(fresh.critics, new.critics);
    assert_eq!(fresh.targets, new.targets);
    assert_eq!(fresh.actor, trained.actor);
    assert_eq!(fresh.alpha(), trained.alpha());
    // Its critic optimiser starts over (its moments with it).
    assert!(trained.critic_adam_steps() > 0);
    assert_eq!(fresh.critic_adam_steps(), 0);
    // Fresh actor: the one a new agent of the same seed starts with, a fresh actor
    // optimiser; the critics, their targets, their optimiser and α kept.
    let mut actor = trained.clone();
    actor.fresh_actor(11);
    assert_eq!(actor.actor, new.actor);
    assert_ne!(actor.actor, trained.actor);
    assert!(trained.actor_adam_steps() > 0);
    assert_eq!(actor.actor_adam_steps(), 0);
    assert_eq!(actor.critics, trained.critics);
    assert_eq!(actor.targets, trained.targets);
    assert_eq!(actor.critic_adam_steps(), trained.critic_adam_steps());
    assert_eq!(actor.alpha(), trained.alpha());
    // Fresh critic optimiser: the networks all kept, only the critics' Adam state new; its
    // first step then moves the critics as a new agent's first step would (by about lr per
    // weight), unlike the trained optimiser's.
    let mut optimiser = trained.clone();
    optimiser.fresh_critic_optimiser();
    assert_eq!(optimiser.critics, trained.critics);
    assert_eq!(optimiser.targets, trained.targets);
    assert_eq!(optimiser.actor, trained.actor);
    assert_eq!(optimiser.critic_adam_steps(), 0);
    assert_eq!(optimiser.actor_adam_steps(), trained.actor_adam_steps());
    let mut kept = trained.clone();
    optimiser.update(&replay);
    kept.update(&replay);
    assert_eq!(optimiser.critic_adam_steps(), 1);
    assert_ne!(optimiser.critics, kept.critics);
    // Restarted temperature: α = 1 and a fresh optimiser, whose first step moves ln α by
    // the learning rate (Adam's first step is lr·sign(gradient)).
    let mut restarted = trained.clone();
    restarted.restart_temperature(1.0);
    assert_eq!(restarted.alpha(), 1.0);
    assert_eq!(restarted.actor, trained.actor);
    assert_eq!(restarted.critics, trained.critics);
    while restarted.update(&replay).actor_loss.is_none() {}
    let moved = restarted.log_alpha.value.data[0].abs() as f64;
    assert!((moved - sac.lr_alpha).abs() < 1e-6, "ln α moved by {moved}");
}

/// P(0 < T < q) for Student's t with `df` degrees of freedom, by Simpson's rule on the density
/// (Γ through libm's lgamma).
fn t_mass(q: f64, df: f64) -> f64 {
    let c = libm::exp(libm::lgamma((df + 1.0) / 2.0) - libm::lgamma(df / 2.0))
        / libm::sqrt(df * std::f64::consts::PI);
    let f = |x: f64| c * libm::pow(1.0 + x * x / df, -(df + 1.0) / 2.0);
    let n = 20_000;
    let h = q / n as f64;
    let mut s = f(0.0) + f(q);
    for i in 1..n {
        s += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

#[test]
fn the_plateau_quantile_is_students_t_for_its_window() {
    // The integrator against printed tables: t(0.975) for 1, 10 and 48 degrees of freedom.
    for (df, q) in [(1.0, 12.7062), (10.0, 2.2281), (48.0, 2.0106)] {
        assert!(
            (t_mass(q, df) - 0.475).abs() < 5e-5,
            "df {df}: {}",
            t_mass(q, df)
        );
    }
    // The constant the plateau test uses: PLATEAU_WINDOW − 2 degrees of freedom, 97.5 %.
    let df = (super::train::PLATEAU_WINDOW - 2) as f64;
    let mass = t_mass(super::train::T_975_DF48, df);
    assert!((mass - 0.475).abs() < 1e-10, "{mass}");
}

/// The speed after step k is the mean of the steps from k on: with the first k steps' mean
/// (an evaluation cut at k steps, the same deterministic run), k·v_head + (n − k)·v_after is
/// n·v over the whole run; asking for it leaves the whole run's numbers as they were; a k at
/// or past the run's end has none.
#[test]
fn the_speed_after_a_step_is_the_mean_of_the_steps_from_it() {
    let (sac_cfg, mut cfg) = config();
    let mut agent = Sac::new(2, 1, sac_cfg, 7);
    let mut replay = Replay::new(sac_cfg.replay_capacity, 2, 1);
    cfg.episodes = 4;
    train_point_mass(&mut agent, &mut replay, &cfg, 7);
    let mut eval = |max_steps: usize, from: usize| {
        let c = TrainConfig {
            max_steps,
            eval_speed_from: from,
            ..cfg
        };
        let mut env = PointMass::new(1.0);
        super::train::evaluate(&mut env, &mut DistanceReward, &mut agent, &c, 3)
    };
    let (n, k) = (30, 12);
    let whole = eval(n, 0);
    let split = eval(n, k);
    let head = eval(k, 0);
    assert!(whole.speed_after.is_nan());
    assert_eq!(split.speed.to_bits(), whole.speed.to_bits());
    assert_eq!(split.ret.to_bits(), whole.ret.to_bits());
    let recombined = (k as f64 * head.speed + (n - k) as f64 * split.speed_after) / n as f64;
    assert!(
        (recombined - whole.speed).abs() < 1e-12 * whole.speed.abs().max(1.0),
        "{recombined} vs {}",
        whole.speed
    );
    assert!(
        split.speed_after != head.speed,
        "the point mass accelerates"
    );
    assert!(eval(n, n).speed_after.is_nan());
}

#[test]
fn an_update_block_by_block_has_the_bits_of_the_whole_batch() {
    let (mut sac, _) = config();
    sac.batch = 300;
    sac.l2_critic = 1e-4;
    sac.grad_clip = Some(1.0);
    for join in [super::sac::JoinKind::Concat, super::sac::JoinKind::Add] {
        sac.join = join;
        let mut replay = Replay::new(1024, 3, 2);
        for i in 0..700 {
            let x = (i as f64 * 0.37).sin();
            let obs = [x, -0.5 * x, (i % 7) as f64 / 7.0];
            let act = [(x + 1.0) / 2.0, (i % 5) as f64 / 5.0];
            let next = [x * x, x, 0.25];
            replay.push(&obs, &act, x - 0.2, &next, i % 50 == 49);
        }
        // One block (the whole batch, Store::Set), uneven blocks, and blocks of one row.
        let run = |block: usize| {
            let mut agent = Sac::new(3, 2, sac, 5);
            agent.set_block_rows(block);
            let stats: Vec<_> = (0..4).map(|_| agent.update(&replay)).collect();
            let bits: Vec<u64> = stats
                .iter()
                .flat_map(|s| [Some(s.critic_loss), s.actor_loss, s.entropy, Some(s.alpha)])
                .map(|v| v.expect("the actor updates every time").to_bits())
                .collect();
            (bits, agent.weight_bits())
        };
        // On one thread and on several (products split by rows, the critics and the actor's
        // branches each on a thread); the thread count is the process's, so hold its lock.
        let _lock = crate::tensor::pool::SETTING_LOCK
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let _keep = crate::tensor::pool::keep_setting();
        crate::tensor::pool::set_threads(1);
        let whole = run(300);
        for threads in [1, 2, 3] {
            crate::tensor::pool::set_threads(threads);
            for block in [64, 1] {
                assert_eq!(
                    run(block),
                    whole,
                    "{join:?}, blocks of {block} rows, {threads} threads"
                );
            }
        }
    }
}
