//! Plots from a synthetic run: figure files of the requested size with the expected curves, typed
//! errors on broken input, skipped figures named, the comparison chart, and the CLI.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, UNIX_EPOCH};

use clampd::plot::{
    Figure, PlotArgs, PlotError, PlotOptions, plot_comparison, plot_file, read_report,
};
use clampd::telemetry::{
    CsvWriter, Event, Metadata, ParseErrorKind, Schema, Source, TelemetryError, sidecar_path,
};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("clampd-plot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Colours the figures use (see `clampd::plot`).
const ACTUAL: [u8; 3] = [31, 119, 180];
const DESIRED: [u8; 3] = [214, 39, 40];
const TRUTH: [u8; 3] = [44, 160, 44];
const LIMIT: [u8; 3] = [0, 0, 0];

/// A synthetic 4 s clamping run at 1 kHz: the squeeze force follows a target that steps up at
/// two load events; pushes move the object and raise ‖τ̂_l‖ inside their windows; left joint 6
/// creeps towards its 0.8 rad limit and stays below it.
fn synthetic_run(dir: &Path, ground_truth: bool) -> PathBuf {
    let schema = Schema::clampd(ground_truth);
    let idx = |name: &str| schema.index_of(name).expect("contract column");
    let meta = Metadata::new(
        if ground_truth {
            Source::Sim
        } else {
            Source::Robot
        },
        "synthetic_fig5_fig7_fig9",
        1000.0,
        UNIX_EPOCH + Duration::from_secs(1_797_245_766),
    )
    .with_event(Event::at(1.5, "load +0.8 kg").expect("event"))
    .with_event(Event::at(2.5, "load +0.8 kg").expect("event"))
    .with_event(Event::window(3.0, 3.4, "push box x").expect("event"))
    .with_event(Event::window(3.5, 3.8, "pull arms").expect("event"));
    let path = dir.join(if ground_truth { "sim.csv" } else { "robot.csv" });
    let file = std::io::BufWriter::new(std::fs::File::create(&path).expect("create"));
    let mut w = CsvWriter::new(file, &path, &schema, &meta)
        .and_then(|w| w.with_sidecar(sidecar_path(&path)))
        .expect("header");
    let mut row = vec![0.0; schema.len()];
    let mut squeeze = 0.0;
    let bump = |t: f64, a: f64, b: f64| {
        if t > a && t < b {
            (std::f64::consts::PI * (t - a) / (b - a)).sin()
        } else {
            0.0
        }
    };
    for k in 0..4000 {
        let t = k as f64 * 1e-3;
        let target = if t < 0.5 {
            0.0
        } else {
            20.0 * ((t - 0.5) / 0.5).min(1.0)
                + if t >= 1.5 { 8.0 } else { 0.0 }
                + if t >= 2.5 { 8.0 } else { 0.0 }
        };
        squeeze += (target - squeeze) * (1e-3 / 0.05);
        row.fill(0.0);
        row[idx("t")] = t;
        row[idx("phase")] = if t < 0.5 { 0.0 } else { 1.0 };
        row[idx("squeeze_target")] = target;
        row[idx("squeeze")] = squeeze + 0.2 * (t * 40.0).sin();
        row[idx("squeeze_cmd")] = target + 2.0 * (target - squeeze);
        let dx = 4e-3 * bump(t, 3.0, 3.4);
        let dy = -3e-3 * bump(t, 3.5, 3.8);
        row[idx("obj_x")] = 0.55 + dx;
        row[idx("obj_y")] = dy;
        row[idx("obj_z")] = 1.0 + 0.5e-3 * bump(t, 3.0, 3.4);
        row[idx("obj_d_x")] = 0.55;
        row[idx("obj_d_z")] = 1.0;
        for j in 1..=7 {
            let jf = j as f64;
            row[idx(&format!("tau_l_left_j{j}"))] = 0.1 * jf + 2.0 * bump(t, 3.0, 3.4);
            row[idx(&format!("tau_l_right_j{j}"))] = 0.1 * jf + 1.5 * bump(t, 3.5, 3.8);
            row[idx(&format!("qlim_hi_left_j{j}"))] = if j == 6 { 0.8 } else { 2.9 };
        }
        let q6 = 0.79 - 0.29 * (-t / 1.2).exp();
        row[idx("q_left_j6")] = q6;
        row[idx("q_target_left_j6")] = q6 + 0.005;
        row[idx("step_us")] = 300.0 + 20.0 * (t * 7.0).sin();
        if ground_truth {
            row[idx("gt_squeeze")] = squeeze + 0.8;
            row[idx("gt_box_x")] = 0.55 + dx;
        }
        w.write_row(&row).expect("row");
    }
    w.finish().expect("finish");
    path
}

struct Png {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
}

impl Png {
    fn open(path: &Path) -> Png {
        let file = std::fs::File::open(path).expect("png exists");
        let mut reader = png::Decoder::new(file).read_info().expect("png header");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("png data");
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        let channels = match info.color_type {
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => panic!("unexpected colour type {other:?}"),
        };
        let rgb = buf[..info.buffer_size()]
            .chunks(channels)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        Png {
            width: info.width,
            height: info.height,
            rgb,
        }
    }

    fn count(&self, color: [u8; 3]) -> usize {
        self.rgb.chunks(3).filter(|p| *p == color).count()
    }

    /// Non-white pixels in rows `y0..y1`.
    fn ink_in_rows(&self, y0: u32, y1: u32) -> usize {
        let w = self.width as usize * 3;
        self.rgb[y0 as usize * w..y1 as usize * w]
            .chunks(3)
            .filter(|p| *p != [255, 255, 255])
            .count()
    }
}

#[test]
fn a_simulated_run_gives_the_three_figures_at_the_requested_size_with_their_curves() {
    let dir = scratch("sim");
    let run = synthetic_run(&dir, true);
    let out = dir.join("figs");
    let opts = PlotOptions {
        width: 1200,
        height: 700,
    };
    let report = plot_file(&run, &out, &opts).expect("plots");
    assert!(report.skipped.is_empty(), "{:?}", report.skipped);
    let names: Vec<_> = report
        .written
        .iter()
        .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "fig5_internal_force.png",
            "fig7_disturbances.png",
            "fig9_joint6_limit.png"
        ]
    );
    for p in &report.written {
        let png = Png::open(p);
        assert_eq!((png.width, png.height), (1200, 700), "{}", p.display());
        // The caption (top band) holds rendered text from the embedded font.
        assert!(
            png.ink_in_rows(0, 45) > 300,
            "no caption text in {}",
            p.display()
        );
    }
    let fig5 = Png::open(&out.join(Figure::InternalForce.file_name()));
    assert!(fig5.count(ACTUAL) > 1000, "actual force curve missing");
    assert!(fig5.count(DESIRED) > 500, "desired force curve missing");
    assert!(
        fig5.count(TRUTH) > 1000,
        "ground-truth curve missing in a sim run"
    );
    let fig7 = Png::open(&out.join(Figure::Disturbances.file_name()));
    assert!(
        fig7.count(ACTUAL) > 500 && fig7.count(DESIRED) > 500,
        "τ̂_l norms missing"
    );
    let fig9 = Png::open(&out.join(Figure::Joint6Limit.file_name()));
    assert!(fig9.count(ACTUAL) > 1000, "joint 6 curve missing");
    assert!(fig9.count(LIMIT) > 500, "limit line missing");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_robot_run_has_no_ground_truth_curve() {
    let dir = scratch("robot");
    let run = synthetic_run(&dir, false);
    let out = dir.join("figs");
    let opts = PlotOptions {
        width: 800,
        height: 450,
    };
    plot_file(&run, &out, &opts).expect("plots");
    let fig5 = Png::open(&out.join(Figure::InternalForce.file_name()));
    assert_eq!((fig5.width, fig5.height), (800, 450));
    assert_eq!(
        fig5.count(TRUTH),
        0,
        "no gt_squeeze column, no ground-truth curve"
    );
    assert!(fig5.count(ACTUAL) > 300);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn figures_whose_columns_are_missing_are_skipped_and_named() {
    let dir = scratch("skip");
    let schema =
        Schema::from_pairs([("t", "s"), ("squeeze", "N"), ("squeeze_target", "N")]).expect("s");
    let meta = Metadata::new(Source::Robot, "minimal", 500.0, UNIX_EPOCH);
    let path = dir.join("minimal.csv");
    let mut w = CsvWriter::new(
        std::fs::File::create(&path).expect("create"),
        &path,
        &schema,
        &meta,
    )
    .and_then(|w| w.with_sidecar(sidecar_path(&path)))
    .expect("header");
    for k in 0..100 {
        let t = k as f64 * 2e-3;
        w.write_row(&[t, 10.0 + t, 10.0]).expect("row");
    }
    w.finish().expect("finish");
    let report = plot_file(&path, &dir.join("figs"), &PlotOptions::default()).expect("plots");
    assert_eq!(report.written.len(), 1);
    let skipped: Vec<_> = report
        .skipped
        .iter()
        .map(|s| (s.figure, s.missing_column.as_str()))
        .collect();
    assert_eq!(
        skipped,
        [
            (Figure::Disturbances, "obj_x"),
            (Figure::Joint6Limit, "q_left_j6")
        ]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn plotting_a_truncated_file_fails_naming_the_file_and_line() {
    let dir = scratch("truncated");
    let run = synthetic_run(&dir, true);
    let text = std::fs::read(&run).expect("read");
    let cut = dir.join("cut.csv");
    std::fs::write(&cut, &text[..text.len() * 2 / 3]).expect("write");
    std::fs::copy(sidecar_path(&run), sidecar_path(&cut)).expect("sidecar");
    let lines = text[..text.len() * 2 / 3]
        .iter()
        .filter(|&&b| b == b'\n')
        .count();
    match plot_file(&cut, &dir.join("figs"), &PlotOptions::default()) {
        Err(PlotError::Telemetry(TelemetryError::Parse {
            file, line, kind, ..
        })) => {
            assert_eq!(file, cut);
            assert_eq!(
                line,
                lines + 1,
                "the cut line is the one after the last newline"
            );
            assert_eq!(kind, ParseErrorKind::TruncatedLine);
        }
        other => panic!("expected a truncation error, got {other:?}"),
    }
    assert!(
        !dir.join("figs").exists(),
        "nothing is written for a broken file"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn plotting_a_foreign_csv_fails_naming_the_file() {
    let dir = scratch("foreign");
    let path = dir.join("excel.csv");
    std::fs::write(&path, "time;force\n0;1\n").expect("write");
    let err = plot_file(&path, &dir.join("figs"), &PlotOptions::default()).unwrap_err();
    assert!(
        matches!(
            &err,
            PlotError::Telemetry(TelemetryError::Parse {
                line: 1,
                column: 1,
                kind: ParseErrorKind::NotTelemetry { .. },
                ..
            })
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("excel.csv:1:1"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn write_report(dir: &Path, name: &str, json: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, json).expect("write report");
    p
}

#[test]
fn the_comparison_chart_has_a_bar_per_strategy_and_bad_reports_are_named() {
    let dir = scratch("compare");
    let reports = [
        write_report(
            &dir,
            "hqp.json",
            r#"{"scenario":"pull_arms","strategy":"hqp","held":true,"max_box_displacement_arm_only_m":0.004,"max_joint_limit_violation_rad":0.0,"notes":"x"}"#,
        ),
        write_report(
            &dir,
            "b1.json",
            r#"{"strategy":"arm_only","held":true,"max_box_displacement_arm_only_m":0.031,"max_joint_limit_violation_rad":0.12}"#,
        ),
        write_report(
            &dir,
            "b2.json",
            r#"{"strategy":"no_limits","held":false,"max_box_displacement_arm_only_m":0.2,"max_joint_limit_violation_rad":0.35}"#,
        ),
    ];
    let parsed: Vec<_> = reports
        .iter()
        .map(|p| read_report(p).expect("report"))
        .collect();
    assert_eq!(parsed[0].strategy, "hqp");
    assert_eq!(parsed[0].scenario.as_deref(), Some("pull_arms"));
    assert_eq!(parsed[1].scenario, None);
    assert_eq!(parsed[2].held, Some(false));
    assert_eq!(
        parsed[1].metrics,
        [
            ("max_box_displacement_arm_only_m".to_owned(), 0.031),
            ("max_joint_limit_violation_rad".to_owned(), 0.12)
        ]
    );
    let out = dir.join("comparison.png");
    let opts = PlotOptions {
        width: 1000,
        height: 600,
    };
    plot_comparison(&parsed, &out, &opts).expect("chart");
    let png = Png::open(&out);
    assert_eq!((png.width, png.height), (1000, 600));
    for (strategy, color) in [
        ("hqp", [31, 119, 180]),
        ("arm_only", [255, 127, 14]),
        ("no_limits", [44, 160, 44]),
    ] {
        assert!(png.count(color) > 200, "no bar for {strategy}");
    }
    let bad = write_report(&dir, "bad.json", r#"{"held":true}"#);
    match read_report(&bad) {
        Err(PlotError::Report { file, reason }) => {
            assert_eq!(file, bad);
            assert!(reason.contains("strategy"), "{reason}");
        }
        other => panic!("expected a report error, got {other:?}"),
    }
    let broken = write_report(&dir, "broken.json", "{\"strategy\": \"hqp\",\n");
    assert!(matches!(
        read_report(&broken),
        Err(PlotError::Report { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn command_line_arguments_are_classified_and_checked() {
    let args = PlotArgs::parse(
        [
            "run.csv", "a.json", "--out", "figs", "--size", "640x480", "b.JSON",
        ]
        .map(String::from),
    )
    .expect("valid");
    assert_eq!(args.telemetry, [PathBuf::from("run.csv")]);
    assert_eq!(
        args.reports,
        [PathBuf::from("a.json"), PathBuf::from("b.JSON")]
    );
    assert_eq!((args.options.width, args.options.height), (640, 480));
    for bad in [
        vec!["run.csv"],
        vec!["--out", "figs"],
        vec!["run.csv", "--out", "x", "--size", "10x10"],
        vec!["run.csv", "--out", "x", "--bogus"],
    ] {
        assert!(
            matches!(
                PlotArgs::parse(bad.iter().map(|s| s.to_string())),
                Err(PlotError::Usage(_))
            ),
            "{bad:?} accepted"
        );
    }
}

#[test]
fn the_binary_writes_figures_and_exits_non_zero_naming_a_broken_file() {
    let dir = scratch("cli");
    let run = synthetic_run(&dir, true);
    let report = write_report(
        &dir,
        "hqp.json",
        r#"{"strategy":"hqp","held":true,"max_box_displacement_arm_only_m":0.004}"#,
    );
    let out = dir.join("figs");
    let status = Command::new(env!("CARGO_BIN_EXE_clampd-plot"))
        .arg(&run)
        .arg(&report)
        .arg("--out")
        .arg(&out)
        .args(["--size", "640x360"])
        .output()
        .expect("run clampd-plot");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    for f in [
        "fig5_internal_force.png",
        "fig7_disturbances.png",
        "fig9_joint6_limit.png",
        "comparison.png",
    ] {
        let png = Png::open(&out.join(f));
        assert_eq!((png.width, png.height), (640, 360), "{f}");
    }
    let cut = dir.join("cut.csv");
    let text = std::fs::read(&run).expect("read");
    std::fs::write(&cut, &text[..text.len() - 10]).expect("write");
    std::fs::copy(sidecar_path(&run), sidecar_path(&cut)).expect("sidecar");
    let failed = Command::new(env!("CARGO_BIN_EXE_clampd-plot"))
        .arg(&cut)
        .arg("--out")
        .arg(dir.join("none"))
        .output()
        .expect("run clampd-plot");
    assert_eq!(failed.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(
        stderr.contains(&format!("{}:", cut.display())) && stderr.contains("truncated"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
