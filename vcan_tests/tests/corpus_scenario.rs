//! The bad-input corpus of scenario files (`tests/corpus/scenario/`): every case is refused by
//! [`Scenario::from_file`] (what `clampd-sim` calls) with the named error of its `.expect` file,
//! a line `KEY` or `KEY ~ TEXT` (`(parse)` for a file that does not parse), and a short message.

use std::path::{Path, PathBuf};

use vcan_tests::scenario::{Scenario, ScenarioError};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_owned()
}

/// The key of the error; several errors (every one is reported): their keys, comma-separated.
fn key_of(e: &ScenarioError) -> String {
    match e {
        ScenarioError::Invalid { key, .. } => key.clone(),
        ScenarioError::Parse { .. } => "(parse)".into(),
        ScenarioError::Io { .. } => "(file)".into(),
        ScenarioError::Several { errors, .. } => {
            errors.iter().map(key_of).collect::<Vec<_>>().join(", ")
        }
    }
}

#[test]
fn every_bad_scenario_of_the_corpus_is_refused_with_its_named_error() {
    let dir = repo_root().join("tests/corpus/scenario");
    let mut cases: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("corpus directory")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("toml"))
        .collect();
    cases.sort();
    assert!(cases.len() >= 25, "{} scenario cases", cases.len());
    let mut failures = Vec::new();
    for case in &cases {
        let name = case
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let expect = std::fs::read_to_string(case.with_extension("expect")).expect("expect file");
        let line = expect.lines().next().unwrap_or_default().trim();
        let (key, needle) = line.split_once(" ~ ").unwrap_or((line, ""));
        match Scenario::from_file(case) {
            Ok(_) => failures.push(format!("{name}: accepted")),
            Err(e) => {
                let msg = e.to_string();
                if key_of(&e) != key.trim() || !msg.contains(needle.trim()) {
                    failures.push(format!(
                        "{name}: got `{}`: {msg}, expected {line}",
                        key_of(&e)
                    ));
                } else if msg.len() > 2048 {
                    failures.push(format!("{name}: message of {} bytes", msg.len()));
                } else {
                    println!("scenario/{name}: {msg}");
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

/// The shipped scenarios pass the same validation (so the ranges are not narrower than the
/// paper's experiments).
#[test]
fn the_shipped_scenarios_are_within_the_physical_ranges() {
    let dir = repo_root().join("config/scenarios");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("scenarios") {
        let p = e.expect("entry").path();
        if p.extension().and_then(|e| e.to_str()) == Some("toml") {
            Scenario::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 6);
}

/// Issue 21 item 13: a diverged run wrote `null` into report.json and printed "inf mm"; a report
/// with a non-finite measure is refused naming the field, and never written.
#[test]
fn a_report_with_a_non_finite_measure_is_refused_not_written_as_null() {
    let mut r = vcan_tests::sim::Report {
        scenario: "s".into(),
        strategy: "hqp".into(),
        squeeze_mode: "optimized".into(),
        simulated_s: 1.0,
        cycles: 1000,
        wall_s: 0.1,
        speed_vs_real_time: 10.0,
        held: true,
        clamped: true,
        contact_final: true,
        max_slip_m: 0.0,
        box_drop_m: 0.0,
        max_box_displacement_arm_only_m: 0.0,
        max_box_displacement_box_push_m: 0.0,
        max_joint_limit_violation_rad: 0.0,
        max_left_j6_rad: 0.5,
        internal_force_min_n: 10.0,
        internal_force_max_n: 20.0,
        internal_force_final_n: 15.0,
        mu_hat_final: [0.1875; 2],
        true_normal_force_final_n: 15.0,
        support_force_final_n: 0.0,
        tau_ext_rmse_nm: [0.1, 0.1],
        step_us_p50: 5.0,
        step_us_p99: 7.0,
        step_us_max: 9.0,
        faults: Vec::new(),
        warnings: Vec::new(),
        slip_over_1mm_s: None,
        slip_named_s: None,
        final_state: "clamped".into(),
    };
    assert!(vcan_tests::sim::non_finite_fields(&r).is_empty());
    r.max_box_displacement_box_push_m = f64::INFINITY;
    r.tau_ext_rmse_nm[1] = f64::NAN;
    assert_eq!(
        vcan_tests::sim::non_finite_fields(&r),
        vec!["max_box_displacement_box_push_m", "tau_ext_rmse_nm[1]"]
    );
    let path = std::env::temp_dir().join(format!("report-null-{}.json", std::process::id()));
    let err = vcan_tests::sim::write_json(&path, &r).expect_err("refused");
    assert!(
        err.to_string().contains("max_box_displacement_box_push_m"),
        "{err}"
    );
    assert!(!path.exists());
}
