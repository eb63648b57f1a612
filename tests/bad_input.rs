//! Every kind of bad input gets one line `place: what was wrong, what was expected`, exit
//! code 2, and nothing written to the results folder (issue 2).

mod common;

use common::{scratch, softq, stderr};

const GOOD: &str = r#"
[experiment]
name = "fixture"
title = "A small valid experiment"
reproduces = ["Fig. expert"]

[grid]
"stage.gait.gains" = ["training", "collection"]

[stage.gait]
kind = "gait_table"
robot = "robots/softq.toml"
periods = 1

[stage.inverse]
kind = "tendon_inverse"
from = "gait"

[[table]]
name = "t"
stage = "inverse"

[profile.quick]
"stage.gait.ts" = 0.1
"#;

/// A figure of the inverse stage's table, its panel to be completed by each case.
const FIGURE: &str = "\n[[figure]]\nname = \"f\"\nstage = \"inverse\"\ntitle = \"t\"\nx = { column = \"t_s\", label = \"t\" }\n\n[[figure.panel]]\n";

/// A claim with one check, to be completed by each case.
const CLAIM: &str =
    "\n[[claim]]\nid = \"c\"\nsays = \"s\"\nat = \"§1\"\npaper = \"1\"\n\n[[claim.check]]\n";

/// Runs `check`/`run` on a spec text with extra args; returns the one error line, with the
/// scratch path replaced by `<dir>`.
fn fails(name: &str, text: &str, cmd: &str, extra: &[&str]) -> String {
    let dir = scratch(name);
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, text).unwrap();
    let mut args = vec![cmd, spec.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = softq(&dir, &args);
    let err = stderr(&out);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{name}: expected exit code 2, got {:?}: {err}",
        out.status
    );
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{name}: expected one line, got {err}"
    );
    assert!(
        !dir.join("results").exists(),
        "{name}: results folder was created"
    );
    assert!(
        !dir.join("figures").exists(),
        "{name}: figures folder was created"
    );
    err.trim_end().replace(dir.to_str().unwrap(), "<dir>")
}

#[test]
fn every_kind_of_bad_spec_is_one_line_with_exit_code_2() {
    let with = |from: &str, to: &str| {
        assert!(GOOD.contains(from), "fixture lacks {from:?}");
        GOOD.replacen(from, to, 1)
    };
    let cases: Vec<(&str, String, &str, Vec<&str>)> = vec![
        ("malformed_toml", with("periods = 1\n", "periods = = 1\n"), "check", vec![]),
        ("unknown_key", with("periods = 1\n", "perods = 1\n"), "check", vec![]),
        ("unknown_top_level_key", format!("{GOOD}\n[outputs]\nx = 1\n"), "check", vec![]),
        ("wrong_type", with("periods = 1\n", "periods = \"one\"\n"), "check", vec![]),
        ("unknown_enum_value", with("[\"training\", \"collection\"]", "[\"training\", \"colection\"]"), "check", vec![]),
        ("zero_count", with("periods = 1\n", "periods = 0\n"), "check", vec![]),
        ("negative_period", with("periods = 1\n", "periods = 1\nperiod = -0.8\n"), "check", vec![]),
        ("zero_ts", with("periods = 1\n", "periods = 1\nts = 0.0\n"), "check", vec![]),
        ("empty_grid", with("[\"training\", \"collection\"]", "[]"), "check", vec![]),
        ("unknown_stage_kind", with("kind = \"gait_table\"", "kind = \"gait_tabel\""), "check", vec![]),
        ("unknown_input_stage", with("from = \"gait\"", "from = \"giat\""), "check", vec![]),
        ("unknown_output_stage", with("stage = \"inverse\"", "stage = \"invers\""), "check", vec![]),
        (
            "wrong_input_kind",
            with("periods = 1\n", "periods = 1\n\n[stage.again]\nkind = \"tendon_inverse\"\nfrom = \"inverse\"\n"),
            "check",
            vec![],
        ),
        ("kind_not_a_string", with("kind = \"gait_table\"", "kind = 3"), "check", vec![]),
        (
            "cycle",
            with("periods = 1\n", "periods = 1\n\n[stage.a]\nkind = \"tendon_inverse\"\nfrom = \"b\"\n\n[stage.b]\nkind = \"tendon_inverse\"\nfrom = \"a\"\n"),
            "check",
            vec![],
        ),
        ("unknown_profile_in_file", format!("{GOOD}\n[profile.fast]\nx = 1\n"), "check", vec![]),
        ("set_unknown_key", GOOD.to_string(), "run", vec!["--set", "stage.gait.nope=3"]),
        ("set_unknown_table", GOOD.to_string(), "run", vec!["--set", "stage.gaitt.periods=3"]),
        ("set_out_of_range", GOOD.to_string(), "run", vec!["--set", "stage.gait.ts=-1"]),
        ("set_without_value", GOOD.to_string(), "run", vec!["--set", "stage.gait.ts"]),
        ("missing_robot_file", with("robots/softq.toml", "robots/nope.toml"), "check", vec![]),
        ("table_without_stage_or_rows", with("stage = \"inverse\"", "file = \"table\""), "check", vec![]),
        ("summary_rows_without_columns", with("stage = \"inverse\"", "rows = [{ label = \"a\", from = [\"inverse\"] }]"), "check", vec![]),
        ("summary_unknown_column", with("stage = \"inverse\"", "columns = [\"nope\"]\nrows = [{ label = \"a\", from = [\"inverse\", \"gait:table\"] }]"), "check", vec![]),
        ("claim_test_needs_expected", format!("{GOOD}{CLAIM}test = \"value\"\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("claim_unknown_test", format!("{GOOD}{CLAIM}test = \"bigger\"\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("claim_unknown_column", format!("{GOOD}{CLAIM}test = \"above\"\nthreshold = 0.0\na = {{ stage = \"inverse\", column = \"nope\" }}\n"), "check", vec![]),
        ("claim_order_without_b", format!("{GOOD}{CLAIM}test = \"greater\"\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("claim_only_matches_nothing", format!("{GOOD}{CLAIM}test = \"above\"\nthreshold = 0.0\na = {{ stage = \"inverse\", column = \"t_s\", only = {{ \"stage.gait.gains\" = \"fast\" }} }}\n"), "check", vec![]),
        ("claim_without_checks", format!("{GOOD}\n[[claim]]\nid = \"c\"\nsays = \"s\"\nat = \"§1\"\npaper = \"1\"\n"), "check", vec![]),
        ("claim_duplicate_id", format!("{GOOD}{CLAIM}test = \"above\"\nthreshold = 0.0\na = {{ stage = \"inverse\", column = \"t_s\" }}\n{CLAIM}test = \"above\"\nthreshold = 0.0\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("config_table_unknown_key", format!("{GOOD}\n[[table]]\nname = \"h\"\nconfig = [\"gait\"]\nhyperparameters = [{{ key = \"nope.x\", label = \"l\", paper = [\"1\"] }}]\n"), "check", vec![]),
        ("config_table_paper_count", format!("{GOOD}\n[[table]]\nname = \"h\"\nconfig = [\"gait\"]\nhyperparameters = [{{ key = \"periods\", label = \"l\", paper = [\"1\", \"2\"] }}]\n"), "check", vec![]),
        ("table_with_rows_and_config", format!("{GOOD}\n[[table]]\nname = \"h\"\nconfig = [\"gait\"]\nhyperparameters = [{{ key = \"periods\", label = \"l\", paper = [\"1\"] }}]\ncolumns = [\"t_s\"]\nrows = [{{ label = \"a\", from = [\"nope\"] }}]\n"), "check", vec![]),
        ("table_with_stage_and_rows", with("stage = \"inverse\"", "stage = \"inverse\"\ncolumns = [\"t_s\"]\nrows = [{ label = \"a\", from = [\"inverse\"] }]"), "check", vec![]),
        ("summary_unknown_source_file", with("stage = \"inverse\"", "columns = [\"t_s\"]\nrows = [{ label = \"a\", from = [\"gait:trace\"] }]"), "check", vec![]),
        // A key of another kind of table, which that kind would ignore.
        ("summary_with_a_file", with("stage = \"inverse\"", "file = \"table\"\ncolumns = [\"t_s\"]\nrows = [{ label = \"a\", from = [\"inverse\"] }]"), "check", vec![]),
        ("stage_table_with_hyperparameters", with("stage = \"inverse\"", "stage = \"inverse\"\nhyperparameters = [{ key = \"periods\", label = \"l\", paper = [\"1\"] }]"), "check", vec![]),
        // A field the check's test does not use (it would be ignored), and two tolerances.
        ("claim_threshold_on_an_order_test", format!("{GOOD}{CLAIM}test = \"greater\"\nthreshold = 1.0\na = {{ stage = \"inverse\", column = \"t_s\" }}\nb = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("claim_both_tolerances", format!("{GOOD}{CLAIM}test = \"value\"\nexpected = 1.0\ntolerance = 0.1\nrel_tolerance = 0.1\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("claim_flat_without_tolerance", format!("{GOOD}{CLAIM}test = \"flat\"\nx = \"t_s\"\na = {{ stage = \"inverse\", column = \"t_s\" }}\n"), "check", vec![]),
        ("figure_x_scale_zero", format!("{GOOD}{FIGURE}y_label = \"y\"\nseries = [{{ column = \"t_s\", label = \"a\", x_scale = 0.0 }}]\n"), "check", vec![]),
        ("figure_y_range_reversed", format!("{GOOD}{FIGURE}y_label = \"y\"\ny_min = 1.0\ny_max = 0.5\nseries = [{{ column = \"t_s\", label = \"a\" }}]\n"), "check", vec![]),
        ("figure_x_offset_nan", format!("{GOOD}{FIGURE}y_label = \"y\"\nseries = [{{ column = \"t_s\", label = \"a\", x_offset = nan }}]\n"), "check", vec![]),
        ("summary_reach_with_rows", with("stage = \"inverse\"", "columns = [\"t_s\"]\nrows = [{ label = \"a\", from = [\"inverse\"], rows = { t_s = 1.0 }, reach = { column = \"t_s\", at_least = 1.0 } }]"), "check", vec![]),
        ("summary_reach_unknown_column", with("stage = \"inverse\"", "columns = [\"t_s\"]\nrows = [{ label = \"a\", from = [\"inverse\"], reach = { column = \"nope\", at_least = 1.0 } }]"), "check", vec![]),
        ("config_table_with_columns", format!("{GOOD}\n[[table]]\nname = \"h\"\nconfig = [\"gait\"]\nhyperparameters = [{{ key = \"periods\", label = \"l\", paper = [\"1\"] }}]\ncolumns = [\"t_s\"]\n"), "check", vec![]),
    ];
    let mut lines = Vec::new();
    for (name, text, cmd, extra) in &cases {
        lines.push(format!("{name}: {}", fails(name, text, cmd, extra)));
    }
    insta::assert_snapshot!("bad_spec_messages", lines.join("\n"));
}

/// `--profile` and `--emit` take one of their values (clap's `ValueEnum`): an unknown one is a
/// usage error, exit code 2, that lists the values.
#[test]
fn an_unknown_profile_or_scheduler_lists_the_values() {
    let dir = scratch("unknown_value");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, GOOD).unwrap();
    for (args, first, values) in [
        (
            vec!["check", spec.to_str().unwrap(), "--profile", "fast"],
            "error: invalid value 'fast' for '--profile <PROFILE>'",
            "[possible values: paper, standard, quick]",
        ),
        (
            vec!["plan", spec.to_str().unwrap(), "--emit", "pbs"],
            "error: invalid value 'pbs' for '--emit <SCHEDULER>'",
            "[possible values: slurm]",
        ),
    ] {
        let out = softq(&dir, &args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().next(), Some(first), "{err}");
        assert!(err.contains(values), "{err}");
    }
}

#[test]
fn the_fixture_itself_is_valid() {
    let dir = scratch("fixture_valid");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, GOOD).unwrap();
    let out = softq(&dir, &["check", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn bad_robot_file_points_into_the_robot_file() {
    let dir = scratch("bad_robot");
    let robot = std::fs::read_to_string(common::repo().join("robots/softq.toml")).unwrap();
    std::fs::write(
        dir.join("robot.toml"),
        robot.replace("r_d = 0.017", "r_d = -0.017"),
    )
    .unwrap();
    let spec = GOOD.replace(
        "robots/softq.toml",
        dir.join("robot.toml").to_str().unwrap(),
    );
    let line = fails("bad_robot_inner", &spec, "check", &[]);
    let line = line.replace(dir.to_str().unwrap(), "<robot-dir>");
    assert!(
        line.contains("robot.toml:") && line.contains("expected a finite number > 0, found -0.017"),
        "{line}"
    );
}

#[test]
fn check_validates_every_profile_not_only_the_chosen_one() {
    let text = format!("{GOOD}\n[profile.paper]\n\"stage.gait.periods\" = -2\n");
    let line = fails("bad_paper_profile", &text, "check", &["--profile", "quick"]);
    assert!(
        line.ends_with(
            "stage.gait.periods: expected a whole number from 1 to 1000000000, found -2"
        ),
        "{line}"
    );
}

const WALK: &str = r#"
[experiment]
name = "walk_fixture"
title = "A small valid evaluation"
reproduces = ["Fig. simu"]

[stage.walk]
kind = "evaluate"
robot = "robots/softq.toml"
duration = 0.2

[[table]]
name = "m"
stage = "walk"
columns = ["speed_m_s", "stability"]
paper = { speed_m_s = 0.09 }

[[figure]]
name = "speed"
stage = "walk"
file = "trace"
title = "speed"
x = { column = "t_s", label = "t (s)" }

[[figure.panel]]
y_label = "v (m/s)"
series = [{ column = "v_x_m_s", x = "t_s", label = "v_x" }]
"#;

#[test]
fn bad_evaluation_specs_and_robot_files_are_one_line_with_exit_code_2() {
    let with = |from: &str, to: &str| {
        assert!(WALK.contains(from), "fixture lacks {from:?}");
        WALK.replacen(from, to, 1)
    };
    let dir = scratch("walk_fixture_robots");
    let robot = std::fs::read_to_string(common::repo().join("robots/softq.toml")).unwrap();
    let robot_with = |name: &str, from: &str, to: &str| {
        assert!(robot.contains(from), "robot file lacks {from:?}");
        let path = dir.join(name);
        std::fs::write(&path, robot.replacen(from, to, 1)).unwrap();
        WALK.replace("robots/softq.toml", path.to_str().unwrap())
    };
    let cases: Vec<(&str, String)> = vec![
        (
            "unknown_table_file",
            with("file = \"trace\"", "file = \"trac\""),
        ),
        ("unknown_series_x", with("x = \"t_s\"", "x = \"t_z\"")),
        (
            "paper_column_not_shown",
            with("speed_m_s = 0.09", "cot_j_per_kg_m = 81.0"),
        ),
        (
            "unknown_controller",
            with("duration = 0.2", "duration = 0.2\ncontroller = \"mbrl\""),
        ),
        (
            "agent_controller_without_agent",
            with("duration = 0.2", "duration = 0.2\ncontroller = \"agent\""),
        ),
        (
            "agent_is_not_a_train_stage",
            with(
                "duration = 0.2",
                "duration = 0.2\ncontroller = \"agent\"\nagent = \"other\"",
            ) + "\n[stage.other]\nkind = \"evaluate\"\nrobot = \"robots/softq.toml\"\n",
        ),
        (
            "sampled_actions_of_the_expert",
            with("duration = 0.2", "duration = 0.2\nsampled = true"),
        ),
        (
            "more_snapshots_than_the_skeleton_holds",
            with(
                "duration = 0.2",
                "duration = 0.2\nsnapshots = [0.0, 0.05, 0.1, 0.15, 0.2]",
            ),
        ),
        (
            "robot_unknown_key",
            robot_with("a.toml", "friction = 0.30", "frictoin = 0.30"),
        ),
        (
            "robot_missing_key",
            robot_with("b.toml", "foot_radius = 0.015", ""),
        ),
        (
            "robot_ts_not_whole_substeps",
            robot_with("c.toml", "substep = 0.002", "substep = 0.003"),
        ),
        (
            "robot_negative_variance",
            robot_with(
                "d.toml",
                "noise_var_force = 0.005",
                "noise_var_force = -0.005",
            ),
        ),
    ];
    let mut lines = Vec::new();
    for (name, text) in &cases {
        let line = fails(name, text, "check", &[]).replace(dir.to_str().unwrap(), "<robot-dir>");
        lines.push(format!("{name}: {line}"));
    }
    insta::assert_snapshot!("bad_evaluate_messages", lines.join("\n"));

    let out = softq(&dir, &["bench", "sim", "--seconds", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}

#[test]
fn the_walk_fixture_itself_is_valid() {
    let dir = scratch("walk_fixture_valid");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, WALK).unwrap();
    let out = softq(&dir, &["check", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

const TRAIN: &str = r#"
[experiment]
name = "train_fixture"
title = "A small valid training run"
reproduces = ["SAC check"]

[stage.sac]
kind = "train"
env = { kind = "point_mass", target = 1.0 }
sac = { batch = 16 }
schedule = { episodes = 1, max_steps = 5 }

[[table]]
name = "s"
stage = "sac"
"#;

/// A small collection for the cases that need one.
const COLLECT: &str =
    "\n[stage.d]\nkind = \"collect\"\nrobot = \"robots/softq.toml\"\nsequences = 2\nsteps = 5\n";

#[test]
fn bad_training_specs_are_one_line_with_exit_code_2() {
    let with = |from: &str, to: &str| {
        assert!(TRAIN.contains(from), "fixture lacks {from:?}");
        TRAIN.replacen(from, to, 1)
    };
    let cases: Vec<(&str, String)> = vec![
        (
            "unknown_env_kind",
            with("kind = \"point_mass\"", "kind = \"pointmass\""),
        ),
        ("unknown_env_key", with("target = 1.0", "targt = 1.0")),
        ("unknown_sac_key", with("batch = 16", "bacth = 16")),
        ("wrong_sac_type", with("batch = 16", "batch = \"big\"")),
        (
            "unknown_schedule_key",
            with("max_steps = 5", "max_step = 5"),
        ),
        (
            "unknown_from_stage",
            with(
                "sac = { batch = 16 }",
                "from = \"pre\"\nsac = { batch = 16 }",
            ),
        ),
        ("zero_batch", with("batch = 16", "batch = 0, gamma = 1.5")),
        ("zero_episodes", with("episodes = 1", "episodes = 0")),
        (
            "expert_steps_without_trot",
            with("max_steps = 5 }", "max_steps = 5, expert_steps = 3 }"),
        ),
        (
            "surrogate_model_not_a_fit",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"surrogate\", model = \"other\", data = \"other\" }",
            ) + "\n[stage.other]\nkind = \"train\"\nenv = { kind = \"point_mass\" }\n",
        ),
        (
            "grid_axis_without_sets",
            with(
                "[stage.sac]",
                "[grid]\ntarget = { values = [1.0, 2.0] }\n\n[stage.sac]",
            ),
        ),
        (
            "grid_axis_into_unknown_stage",
            with(
                "[stage.sac]",
                "[grid]\ntarget = { values = [1.0], sets = [\"stage.sac.env.target\", \"stage.nope.env.target\"] }\n\n[stage.sac]",
            ),
        ),
        // Issue 38: the reward's numbers have domains, checked when the spec loads.
        (
            "reward_v_ref_zero",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"softq\", robot = \"robots/softq.toml\", reward = { v_ref = 0 } }",
            ),
        ),
        (
            "reward_v_ref_negative",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"softq\", robot = \"robots/softq.toml\", reward = { v_ref = -1 } }",
            ),
        ),
        (
            "reward_eps4_nan",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"softq\", robot = \"robots/softq.toml\", reward = { eps4 = nan } }",
            ),
        ),
        (
            "reward_ts_set_in_spec",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"softq\", robot = \"robots/softq.toml\", reward = { ts = 0.1 } }",
            ),
        ),
        ("lr_actor_zero", with("batch = 16", "batch = 16, lr_actor = 0")),
        (
            "env_robot_missing",
            with(
                "env = { kind = \"point_mass\", target = 1.0 }",
                "env = { kind = \"softq\", robot = \"robots/nope.toml\" }",
            ),
        ),
        (
            "restart_alpha_without_from",
            with("sac = { batch = 16 }", "restart_alpha = 1.0\nsac = { batch = 16 }"),
        ),
        (
            "fresh_critics_without_from",
            with("sac = { batch = 16 }", "fresh_critics = true\nsac = { batch = 16 }"),
        ),
        (
            "negative_restart_alpha",
            with(
                "sac = { batch = 16 }",
                "from = \"sac\"\nrestart_alpha = -1.0\nsac = { batch = 16 }",
            ),
        ),
        (
            "probe_on_the_point_mass",
            TRAIN.to_string() + "\n[stage.p]\nkind = \"probe\"\nenv = { kind = \"point_mass\" }\n",
        ),
        (
            "probe_of_twelve_motors",
            TRAIN.to_string()
                + "\n[stage.p]\nkind = \"probe\"\nenv = { kind = \"softq\", robot = \"robots/softq.toml\", action_space = \"motors12\" }\n",
        ),
        (
            "transfer_of_zero_steps",
            TRAIN.to_string()
                + "\n[stage.t]\nkind = \"transfer\"\nagent = \"sac\"\nmodel = \"sac\"\ndata = \"sac\"\nsteps = 0\n",
        ),
        (
            "transfer_model_not_a_fit",
            TRAIN.to_string()
                + "\n[stage.t]\nkind = \"transfer\"\nagent = \"sac\"\nmodel = \"sac\"\ndata = \"sac\"\n",
        ),
        // Issue 39 part 4: the policy's own collections and the authors' split.
        (
            "collect_agent_not_a_train",
            TRAIN.to_string() + COLLECT + "\n[stage.e]\nkind = \"collect\"\nrobot = \"robots/softq.toml\"\nsequences = 2\nsteps = 5\nagent = \"d\"\n",
        ),
        (
            "fit_also_not_a_collect",
            TRAIN.to_string() + COLLECT + "\n[stage.f]\nkind = \"fit\"\nfrom = \"d\"\nalso = [\"sac\"]\n",
        ),
        (
            "fit_also_more_than_eight",
            TRAIN.to_string() + COLLECT + "\n[stage.f]\nkind = \"fit\"\nfrom = \"d\"\nalso = [\"d\", \"d\", \"d\", \"d\", \"d\", \"d\", \"d\", \"d\", \"d\"]\n",
        ),
        (
            "fit_holdout_by_unknown",
            TRAIN.to_string() + COLLECT + "\n[stage.f]\nkind = \"fit\"\nfrom = \"d\"\nfit = { holdout_by = \"samples\" }\n",
        ),
        (
            "fit_outliers_window_zero",
            TRAIN.to_string() + COLLECT + "\n[stage.f]\nkind = \"fit\"\nfrom = \"d\"\nfit = { outliers = { window = 0 } }\n",
        ),
        (
            "probe_without_amplitudes",
            TRAIN.to_string()
                + "\n[stage.p]\nkind = \"probe\"\namplitudes = []\nenv = { kind = \"softq\", robot = \"robots/softq.toml\" }\n",
        ),
    ];
    let mut lines = Vec::new();
    for (name, text) in &cases {
        lines.push(format!("{name}: {}", fails(name, text, "check", &[])));
    }
    insta::assert_snapshot!("bad_train_messages", lines.join("\n"));
    let dir = scratch("train_fixture_valid");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, TRAIN).unwrap();
    let out = softq(&dir, &["check", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

const TRAVERSE: &str = r#"
[experiment]
name = "traverse_fixture"
title = "A short traverse on the physical stand-in"
reproduces = ["Fig. real_vx"]

[stage.walk]
kind = "traverse"
robot = "robots/softq_physical.toml"
sensing = "sensors"
controller = "expert_trot"
start_distance = 0.3
max_duration = 0.2

[[table]]
name = "t"
stage = "walk"
"#;

#[test]
fn bad_traverse_specs_and_physical_robot_files_are_one_line_with_exit_code_2() {
    let with = |from: &str, to: &str| {
        assert!(TRAVERSE.contains(from), "fixture lacks {from:?}");
        TRAVERSE.replacen(from, to, 1)
    };
    // Physical robot files beside a copy of their base.
    let dir = scratch("traverse_fixture_robots");
    std::fs::copy(
        common::repo().join("robots/softq.toml"),
        dir.join("softq.toml"),
    )
    .unwrap();
    let physical =
        std::fs::read_to_string(common::repo().join("robots/softq_physical.toml")).unwrap();
    let physical_with = |name: &str, from: &str, to: &str| {
        assert!(physical.contains(from), "physical robot lacks {from:?}");
        let path = dir.join(name);
        std::fs::write(&path, physical.replacen(from, to, 1)).unwrap();
        TRAVERSE.replace("robots/softq_physical.toml", path.to_str().unwrap())
    };
    let cases: Vec<(&str, String)> = vec![
        (
            "unknown_deviation",
            with("sensing", "deviations = \"servos\"\nsensing"),
        ),
        (
            "deviation_of_a_plain_robot",
            with("robots/softq_physical.toml", "robots/softq.toml")
                .replace("sensing = \"sensors\"", "deviations = \"servo\""),
        ),
        (
            "sensors_on_a_robot_without_them",
            with("robots/softq_physical.toml", "robots/softq.toml"),
        ),
        ("unknown_sensing", with("\"sensors\"", "\"lidar\"")),
        (
            "sampled_expert",
            with("controller", "policy = \"sample\"\ncontroller"),
        ),
        (
            "stop_beyond_start",
            with("start_distance = 0.3", "start_distance = 0.05"),
        ),
        (
            "kalman_negative_r",
            with(
                "max_duration = 0.2",
                "max_duration = 0.2\nkalman = { q = [0.01, 1.0], r = -0.1, unit_m = 0.01 }",
            ),
        ),
        (
            "deviation_key_not_in_base",
            physical_with("a.toml", "\"servo.stall_torque\"", "\"servo.stal_torque\""),
        ),
        (
            "deviation_value_of_another_type",
            physical_with(
                "b.toml",
                "\"servo.latency_steps\" = 1",
                "\"servo.latency_steps\" = \"one\"",
            ),
        ),
        (
            "deviation_value_out_of_range",
            physical_with(
                "c.toml",
                "\"servo.stall_torque\" = 0.879",
                "\"servo.stall_torque\" = -0.879",
            ),
        ),
        (
            "deviation_twice",
            physical_with("d.toml", "name = \"mass\"", "name = \"servo\""),
        ),
        (
            "deviation_without_why",
            physical_with(
                "e.toml",
                "why = \"\"\"\nThe model's 0.30",
                "whyy = \"\"\"\nThe model's 0.30",
            ),
        ),
        (
            "sensor_dropout_not_a_probability",
            physical_with("f.toml", "tof_dropout = 0.02", "tof_dropout = 1.5"),
        ),
        (
            "base_missing",
            physical_with("g.toml", "base = \"softq.toml\"", "base = \"nope.toml\""),
        ),
    ];
    let mut lines = Vec::new();
    for (name, text) in &cases {
        let line = fails(name, text, "check", &[]).replace(dir.to_str().unwrap(), "<robot-dir>");
        lines.push(format!("{name}: {line}"));
    }
    insta::assert_snapshot!("bad_traverse_messages", lines.join("\n"));
}

#[test]
fn the_traverse_fixture_itself_is_valid_and_runs() {
    let dir = scratch("traverse_fixture_valid");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, TRAVERSE).unwrap();
    let out = softq(&dir, &["run", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}
