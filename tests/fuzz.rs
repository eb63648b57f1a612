//! Hostile input (issue 14): seeded random mutations of the real specs and robot files, and
//! hand-made extremes (deep nesting, huge numbers, NaN and inf, a grid of 10^9 points, a batch
//! of 2^40), through the spec loader. Every case must give a value or an input error: never a
//! panic, a hang or an allocation failure (which would abort this process). Mutations of a
//! computed spec's outputs go on through rendering: a spec that loads renders or fails with a
//! message.
//!
//! `SOFTQ_FUZZ_CASES` (default 400), `SOFTQ_FUZZ_RENDER_CASES` (default 200) and
//! `SOFTQ_FUZZ_SEED` (default 0) size and seed a run; the long run of the closing note used 10
//! minutes of cases.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use softq::plan::Plan;
use softq::report::{self, Paths};
use softq::rng::Stream;
use softq::runner::Store;
use softq::spec::{self, Profile};

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Tokens a mutation may insert: the shapes that break parsers and validators.
const TOKENS: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "+inf",
    "1e309",
    "-1e309",
    "1e-320",
    "99999999999999999999999",
    "18446744073709551616",
    "-1",
    "0",
    "1099511627776",
    "\"",
    "'",
    "[",
    "]",
    "{",
    "}",
    "=",
    ",",
    ".",
    "\n",
    "\n[grid]\n",
    "\n[[claim]]\n",
    "\n[stage.x]\nkind = \"train\"\n",
    "[[[[",
    "\"\"\"",
    "\\u0000",
    "🦀",
    "true",
    "0x7f",
    "1979-05-27",
    "stage.",
    "robots/",
    "\t",
];

fn mutate(text: &str, rng: &mut Stream) -> Vec<u8> {
    let mut b = text.as_bytes().to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(b.len() as u64 + 1) as usize;
        match rng.below(6) {
            0 if !b.is_empty() => {
                let i = at.min(b.len() - 1);
                b[i] ^= 1 << rng.below(8);
            }
            1 => {
                let end = (at + 1 + rng.below(40) as usize).min(b.len());
                b.drain(at..end);
            }
            2 | 3 => {
                let t = TOKENS[rng.below(TOKENS.len() as u64) as usize];
                b.splice(at..at, t.bytes());
            }
            4 => {
                // Duplicate a chunk (repeated tables and keys).
                let end = (at + rng.below(200) as usize).min(b.len());
                let chunk = b[at..end].to_vec();
                b.splice(at..at, chunk);
            }
            _ => {
                // Replace a number-looking run with a hostile one.
                let t = TOKENS[rng.below(12) as usize];
                let end = b[at..]
                    .iter()
                    .position(|c| !c.is_ascii_digit() && *c != b'.')
                    .map_or(b.len(), |p| at + p);
                b.splice(at..end, t.bytes());
            }
        }
    }
    b
}

/// Loads `bytes` as a spec under every profile; fails on a panic or a slow case.
fn survives(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    for profile in Profile::ALL {
        let start = Instant::now();
        let outcome = std::panic::catch_unwind(|| spec::load(&path, profile, &[]).map(|_| ()));
        if outcome.is_err() {
            return Err(format!(
                "panic ({profile:?}) on:\n{}",
                String::from_utf8_lossy(bytes)
            ));
        }
        if start.elapsed() > Duration::from_secs(5) {
            return Err(format!(
                "{:?} to load ({profile:?}):\n{}",
                start.elapsed(),
                String::from_utf8_lossy(bytes)
            ));
        }
    }
    Ok(())
}

fn files(dir: &str, ext: &str) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .collect();
    out.sort();
    out
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softq-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn mutated_specs_and_robots_give_errors_never_panics() {
    let cases = env_or("SOFTQ_FUZZ_CASES", 400) as usize;
    let seed = env_or("SOFTQ_FUZZ_SEED", 0);
    // A folder of its own: the three tests run side by side and each removes its folder at
    // its end (removing the shared root raced the rendering test's store).
    let dir = scratch().join("specs");
    std::fs::create_dir_all(&dir).unwrap();
    let specs: Vec<String> = files("experiments", "toml")
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    let robots: Vec<String> = files("robots", "toml")
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    let mut rng = Stream::new(seed, "fuzz");
    let start = Instant::now();
    let mut errors = 0;
    for case in 0..cases {
        if rng.below(3) == 0 {
            // A mutated robot file, read through the smallest spec that loads one.
            let robot = mutate(&robots[rng.below(robots.len() as u64) as usize], &mut rng);
            let robot_path = dir.join("robot.toml");
            std::fs::write(&robot_path, &robot).unwrap();
            let spec = format!(
                "[experiment]\nname = \"r\"\ntitle = \"t\"\nreproduces = []\n\n[stage.walk]\nkind = \"evaluate\"\nrobot = \"{}\"\ncontroller = \"expert_trot\"\nduration = 1.0\n",
                robot_path.display()
            );
            if let Err(e) = survives(&dir, "robot_spec.toml", spec.as_bytes()) {
                panic!(
                    "case {case} (robot):\n{e}\n--- robot ---\n{}",
                    String::from_utf8_lossy(&robot)
                );
            }
        } else {
            let spec = mutate(&specs[rng.below(specs.len() as u64) as usize], &mut rng);
            survives(&dir, "spec.toml", &spec).unwrap_or_else(|e| panic!("case {case}: {e}"));
        }
        errors += 1;
    }
    eprintln!(
        "{errors} mutated cases in {:.1} s, seed {seed}",
        start.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Mutations of the outputs of a computed spec (the quick expert walk's tables, figures and
/// claims; its stages and profiles kept, so their artifacts are in the store): every one that
/// loads must render or fail with a message, never panic.
#[test]
fn mutated_outputs_that_load_render_or_fail_with_a_message() {
    let cases = env_or("SOFTQ_FUZZ_RENDER_CASES", 200) as usize;
    let seed = env_or("SOFTQ_FUZZ_SEED", 0);
    let dir = scratch().join("render");
    std::fs::create_dir_all(&dir).unwrap();
    let paths = Paths {
        results: dir.join("results"),
        figures: dir.join("figures"),
    };
    let spec_file = "experiments/expert_walk.toml";
    // `softq` writes into `dir/results` and `dir/figures`, the `paths` above.
    let out = common::softq(&dir, &["run", spec_file, "--profile", "quick"]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    let text = std::fs::read_to_string(spec_file).unwrap();
    let first = |marks: &[&str]| marks.iter().filter_map(|m| text.find(m)).min().unwrap();
    let (from, to) = (
        first(&["\n[[table]]", "\n[[figure]]", "\n[[claim]]"]),
        first(&["\n[profile."]),
    );
    let store = Store::new(&paths.results);
    let mut rng = Stream::new(seed, "fuzz-render");
    let (mut rendered, mut refused, mut not_loaded) = (0, 0, 0);
    for case in 0..cases {
        let mut spec = text.as_bytes()[..from].to_vec();
        spec.extend(mutate(&text[from..to], &mut rng));
        spec.extend(&text.as_bytes()[to..]);
        let path = dir.join("spec.toml");
        std::fs::write(&path, &spec).unwrap();
        let Ok(exp) = spec::load(&path, Profile::Quick, &[]) else {
            not_loaded += 1;
            continue;
        };
        let outcome = std::panic::catch_unwind(|| {
            let plan = Plan::build(std::slice::from_ref(&exp));
            let (part, part_plan, missing) =
                report::complete_part(&exp, &plan.experiments[0], &plan, &store)
                    .expect("the stages are those of the computed spec");
            report::render_experiment(&part, &part_plan, &plan, &store, &paths, &missing)
                .map(|_| ())
        });
        match outcome {
            Ok(Ok(())) => rendered += 1,
            Ok(Err(e)) => {
                assert!(!e.to_string().is_empty(), "case {case}: an empty message");
                refused += 1;
            }
            Err(_) => panic!(
                "case {case}: rendering panicked on:\n{}",
                String::from_utf8_lossy(&spec)
            ),
        }
    }
    eprintln!(
        "{cases} mutated outputs: {rendered} rendered, {refused} refused with a message, \
         {not_loaded} refused by the loader; seed {seed}"
    );
    assert!(
        rendered > 0,
        "no mutation rendered: the test exercised nothing"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A spec text and `--set` overrides.
type Case = (String, Vec<String>);

#[test]
fn extreme_specs_are_refused_quickly() {
    let dir = scratch().join("extremes");
    std::fs::create_dir_all(&dir).unwrap();
    let base = std::fs::read_to_string("experiments/sac_point_mass.toml").unwrap();
    // A key of [stage.sac.sac] replaced by --set (validated like the file).
    let sac = |line: &str| {
        (
            base.clone(),
            vec![format!("stage.sac.sac.{}", line.replace(" = ", "="))],
        )
    };
    let text = |t: String| (t, Vec::<String>::new());
    // Nine named axes of 10 values each: 10^9 grid points.
    let named: String = (0..9)
        .map(|i| {
            format!(
                "a{i} = {{ values = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], sets = [\"stage.sac.schedule.eval_every\"] }}\n"
            )
        })
        .collect();
    let cases: Vec<(&str, Case, &str)> = vec![
        ("grid of 10^9 points", text(base.replacen("[grid]\n", &format!("[grid]\n{named}"), 1)), "expected at most 100000"),
        ("batch of 2^40", sac("batch = 1099511627776"), "sac.batch: expected a whole number from 1 to 1048576"),
        ("replay of 2^40", sac("replay_capacity = 1099511627776"), "sac.replay_capacity: expected a whole number from 1 to 16777216"),
        ("width of 2^30", sac("widths = { critic_obs = [1073741824, 8], critic_act = 8, critic_head = 4, actor_body = [8, 8], actor_branch = 4 }"), "sac.widths.critic_obs: expected a whole number from 1 to 16384"),
        ("NaN learning rate", sac("lr_critic = nan"), "sac.lr_critic: expected a finite number > 0, found nan"),
        ("inf gamma", sac("gamma = inf"), "sac.gamma: expected a number in [0, 1], found inf"),
        ("huge integer", sac("batch = 99999999999999999999999"), ""),
        ("deep nesting", text(format!("a = {}{}\n", "[".repeat(20_000), "]".repeat(20_000))), ""),
        ("huge key", text(format!("{base}\n[profile.standard]\n{} = 1\n", "k".repeat(1 << 20))), ""),
    ];
    for (name, (text, sets), want) in cases {
        let path = dir.join("spec.toml");
        std::fs::write(&path, &text).unwrap();
        let start = Instant::now();
        let result = std::panic::catch_unwind(|| spec::load(&path, Profile::Standard, &sets));
        let took = start.elapsed();
        let err = match result {
            Ok(Err(e)) => e.to_string(),
            Ok(Ok(_)) => panic!("{name}: accepted"),
            Err(_) => panic!("{name}: panicked"),
        };
        assert!(took < Duration::from_secs(5), "{name}: {took:?}");
        assert!(err.contains(want), "{name}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
