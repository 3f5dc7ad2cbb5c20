//! MCAP telemetry: the channel layout covers every column once and its messages match their JSON
//! schemas; a recording through the real-time queue and the writer thread opens in the `mcap`
//! crate's reader with the expected channels, schemas and message content, in python `mcap` (an
//! independent reader), rotates within its size bound, and plots to the same figures as the CSV of
//! the same run.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, UNIX_EPOCH};

use clampd::telemetry::{
    ChannelLayout, Event, FileFormat, FileWriter, JOINT_NAMES, McapWriter, Metadata, PushOutcome,
    Recorder, RecorderConfig, Schema, Source, read_parts, read_path,
};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("clampd-mcap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

fn meta() -> Metadata {
    Metadata::new(
        Source::Sim,
        "mcap_test",
        1000.0,
        UNIX_EPOCH + Duration::new(1_797_245_766, 123_456_789),
    )
    .with_event(Event::at(0.05, "load +0.8 kg").expect("event"))
    .with_event(Event::window(0.1, 0.2, "push box x").expect("event"))
}

/// Row `r` of a synthetic run: column `c` holds a value exact in binary (so JSON text round-trips
/// it bit for bit), `t` advances by 1 ms, squeeze ramps so the plots have curves.
fn row(schema: &Schema, r: usize) -> Vec<f64> {
    (0..schema.len())
        .map(|c| match c {
            0 => r as f64 * 0.001,
            _ => (c as f64) * 0.25 + (r % 64) as f64 * 0.125 - 3.0,
        })
        .collect()
}

fn messages(bytes: &[u8]) -> Vec<(String, String, String, u32, u64, serde_json::Value)> {
    mcap::MessageStream::new(bytes)
        .expect("mcap stream")
        .map(|m| {
            let m = m.expect("message");
            let schema = m.channel.schema.as_ref().expect("schema");
            (
                m.channel.topic.clone(),
                schema.name.clone(),
                format!("{}/{}", schema.encoding, m.channel.message_encoding),
                m.sequence,
                m.log_time,
                serde_json::from_slice(&m.data).expect("JSON message"),
            )
        })
        .collect()
}

#[test]
fn every_clampd_column_is_in_exactly_one_channel_at_a_pointer_its_schema_declares() {
    for gt in [false, true] {
        let schema = Schema::clampd(gt);
        let layout = ChannelLayout::new(&schema);
        let topics: Vec<&str> = layout.channels().iter().map(|c| c.topic()).collect();
        let mut expected = vec![
            "/joint_states",
            "/wrench/left",
            "/wrench/left/raw",
            "/wrench/right",
            "/wrench/right/raw",
            "/joints",
            "/clamp",
        ];
        if gt {
            expected.push("/ground_truth");
        }
        assert_eq!(topics, expected);
        let mut seen = BTreeSet::new();
        for (k, ch) in layout.channels().iter().enumerate() {
            for c in ch.columns() {
                assert!(seen.insert(c), "column {c} in two channels");
                assert_eq!(layout.pointer(c).map(|p| p.0), Some(k));
            }
        }
        assert_eq!(seen.len(), schema.len(), "every column in a channel");
        // Each pointer resolves in a serialized row to the column's value, and names a
        // property path the channel's JSON schema declares.
        let r = row(&schema, 7);
        let mut text = String::new();
        for (c, col) in schema.columns().iter().enumerate() {
            let (k, pointer) = layout.pointer(c).expect("pointer");
            layout.write_message(k, &r, &mut text);
            let msg: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
            assert_eq!(
                msg.pointer(pointer).and_then(|v| v.as_f64()),
                Some(r[c]),
                "{} at {}{pointer}",
                col.header(),
                layout.channels()[k].topic()
            );
            let js = layout.json_schema(&schema, k);
            let mut node = &js;
            for seg in pointer.trim_start_matches('/').split('/') {
                node = if seg.bytes().all(|b| b.is_ascii_digit()) {
                    node.get("items").expect("array items in the schema")
                } else {
                    node.get("properties")
                        .and_then(|p| p.get(seg))
                        .unwrap_or_else(|| panic!("schema of {} lacks {pointer}", topics[k]))
                };
            }
            assert!(
                node.get("type").is_some(),
                "{pointer} has a type in the schema"
            );
        }
    }
    // The JointState view: q as position, q̇ as velocity, torque from current as effort.
    let schema = Schema::clampd(false);
    let layout = ChannelLayout::new(&schema);
    let at = |name: &str| layout.pointer(schema.index_of(name).unwrap()).unwrap();
    assert_eq!(at("q_left_j1"), (0, "/position/0"));
    assert_eq!(at("qd_right_j7"), (0, "/velocity/13"));
    assert_eq!(at("tau_motor_left_j6"), (0, "/effort/5"));
    assert_eq!(at("wrench_left_fz"), (1, "/wrench/force/z"));
    assert_eq!(at("wrench_right_raw_tx"), (4, "/wrench/torque/x"));
    assert_eq!(at("tau_ext_right_j2").1, "/tau_ext/8");
    assert_eq!(at("current_left_j3").1, "/current/2");
    assert_eq!(at("squeeze").1, "/squeeze");
    assert_eq!(at("mu_hat_left").1, "/mu_hat_left");
}

#[test]
fn non_finite_values_are_json_null_and_read_back_as_nan() {
    let schema = Schema::from_pairs([("t", "s"), ("a", "N"), ("b", "N"), ("c", "N")]).unwrap();
    let layout = ChannelLayout::new(&schema);
    let mut text = String::new();
    layout.write_message(0, &[0.5, f64::NAN, f64::INFINITY, -1e-300], &mut text);
    let v: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    assert_eq!(v["a"], serde_json::Value::Null);
    assert_eq!(v["b"], serde_json::Value::Null);
    assert_eq!(v["c"].as_f64(), Some(-1e-300));

    let mut buf = std::io::Cursor::new(Vec::new());
    let mut w = McapWriter::new(&mut buf, "mem.mcap", &schema, &meta(), 0, 4096).unwrap();
    w.write_row(&[0.5, f64::NAN, f64::INFINITY, -1e-300])
        .unwrap();
    w.finish().unwrap();
    let path = scratch("nan").join("nan.mcap");
    std::fs::write(&path, buf.into_inner()).unwrap();
    let t = read_path(&path).expect("read back");
    assert!(t.column("a").unwrap()[0].is_nan());
    assert!(t.column("b").unwrap()[0].is_nan());
    assert_eq!(t.column("c").unwrap()[0], -1e-300);
}

fn record_mcap(dir: &Path, max_bytes: u64, rows: usize) -> (Schema, Vec<PathBuf>) {
    let schema = Schema::clampd(true);
    let config = RecorderConfig {
        dir: dir.to_owned(),
        format: FileFormat::Mcap,
        max_bytes_per_file: max_bytes,
        max_files: 1000,
        queue_rows: rows + 10,
        ..RecorderConfig::default()
    };
    let (rec, mut producer) = Recorder::spawn(config, schema.clone()).expect("spawn");
    let first = rec.start(meta()).expect("start");
    assert_eq!(first.extension().and_then(|e| e.to_str()), Some("mcap"));
    for r in 0..rows {
        assert_eq!(
            producer.push_row(&row(&schema, r)).unwrap(),
            PushOutcome::Queued
        );
        if r == 150 {
            producer.push_event(Event::at(0.15, "fault left_j3").unwrap());
        }
    }
    let summary = rec.stop().expect("stop");
    assert!(summary.failure.is_none(), "{:?}", summary.failure);
    assert_eq!(summary.rows_written, rows as u64);
    (schema, summary.files)
}

#[test]
fn a_recording_opens_in_the_mcap_crate_with_channels_schemas_and_content() {
    let dir = scratch("crate");
    let (schema, files) = record_mcap(&dir, 64 << 20, 300);
    assert_eq!(files.len(), 1);
    let bytes = std::fs::read(&files[0]).unwrap();
    // Chunked and LZ4-compressed, with a summary (the file was closed cleanly).
    let summary = mcap::Summary::read(&bytes)
        .expect("read summary")
        .expect("a summary");
    assert!(!summary.chunk_indexes.is_empty());
    assert!(summary.chunk_indexes.iter().all(|c| c.compression == "lz4"));
    let stats = summary.stats.as_ref().expect("statistics");
    let msgs = messages(&bytes);
    let mut per_topic: BTreeMap<String, (String, String, usize)> = BTreeMap::new();
    for (topic, schema_name, enc, ..) in &msgs {
        per_topic
            .entry(topic.clone())
            .or_insert((schema_name.clone(), enc.clone(), 0))
            .2 += 1;
    }
    let expect = [
        ("/clamp", "clampd.Clamp", 300),
        ("/events", "foxglove.Log", 3),
        ("/ground_truth", "clampd.GroundTruth", 300),
        ("/joint_states", "clampd.JointState", 300),
        ("/joints", "clampd.Joints", 300),
        ("/wrench/left", "clampd.WrenchStamped", 300),
        ("/wrench/left/raw", "clampd.WrenchStamped", 300),
        ("/wrench/right", "clampd.WrenchStamped", 300),
        ("/wrench/right/raw", "clampd.WrenchStamped", 300),
    ];
    assert_eq!(per_topic.len(), expect.len(), "{per_topic:?}");
    for (topic, name, n) in expect {
        let (s, enc, count) = &per_topic[topic];
        assert_eq!(
            (s.as_str(), enc.as_str(), *count),
            (name, "jsonschema/json", n),
            "{topic}"
        );
    }
    assert_eq!(stats.message_count, msgs.len() as u64);
    // One message's content: /joint_states of row 120, shaped like sensor_msgs/JointState.
    let r = row(&schema, 120);
    let (_, _, _, seq, log_time, js) = msgs
        .iter()
        .find(|m| m.0 == "/joint_states" && m.3 == 120)
        .expect("row 120");
    assert_eq!(*seq, 120);
    assert_eq!(*log_time, 120_000_000, "log_time is t in ns");
    assert_eq!(js["header"]["stamp"]["sec"], 0);
    assert_eq!(js["header"]["stamp"]["nanosec"], 120_000_000);
    let names: Vec<&str> = js["name"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(names, JOINT_NAMES);
    let q5 = schema.index_of("q_left_j6").unwrap();
    assert_eq!(js["position"][5].as_f64(), Some(r[q5]));
    let qd = schema.index_of("qd_right_j1").unwrap();
    assert_eq!(js["velocity"][7].as_f64(), Some(r[qd]));
    let tau = schema.index_of("tau_motor_left_j1").unwrap();
    assert_eq!(js["effort"][0].as_f64(), Some(r[tau]));
    let (.., w) = msgs
        .iter()
        .find(|m| m.0 == "/wrench/right" && m.3 == 120)
        .expect("wrench");
    let fz = schema.index_of("wrench_right_fz").unwrap();
    assert_eq!(w["wrench"]["force"]["z"].as_f64(), Some(r[fz]));
    // The run-time event, shaped like foxglove.Log (Foxglove's Log panel) with clampd's fields.
    let (.., ev) = msgs
        .iter()
        .find(|m| m.0 == "/events" && m.5["label"] == "fault left_j3")
        .expect("the run-time event");
    assert_eq!(ev["message"], "fault left_j3");
    assert_eq!(ev["level"], 4, "a fault is an ERROR");
    assert_eq!(ev["timestamp"]["sec"], 0);
    assert_eq!(ev["timestamp"]["nsec"], 150_000_000);
    assert_eq!(ev["start_s"].as_f64(), Some(0.15));
    assert_eq!(ev["end_s"], serde_json::Value::Null);
    let (.., window) = msgs
        .iter()
        .find(|m| m.0 == "/events" && m.5["label"] == "push box x")
        .expect("the scheduled window");
    assert_eq!(
        (window["level"].as_u64(), window["end_s"].as_f64()),
        (Some(2), Some(0.2))
    );
    // The run's metadata record.
    let meta_index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "clampd")
        .expect("clampd metadata");
    let m = mcap::read::metadata(&bytes, meta_index).expect("metadata");
    assert_eq!(m.metadata["format"], "clampd-telemetry");
    assert_eq!(m.metadata["columns"], schema.header_line());
    assert_eq!(m.metadata["start_time"], "2026-12-14T10:56:06.123456789Z");

    // And clampd's own reader gives the rows back bit for bit.
    let t = read_path(&files[0]).expect("read");
    assert!(t.is_complete());
    assert_eq!(t.rows(), 300);
    assert_eq!(t.schema(), &schema);
    for r in [0, 1, 150, 299] {
        let want = row(&schema, r);
        for (c, w) in want.iter().enumerate() {
            let name = schema.columns()[c].name();
            assert_eq!(t.column(name).unwrap()[r], *w, "{name} row {r}");
        }
    }
    let labels: Vec<&str> = t.events().iter().map(|e| e.label.as_str()).collect();
    assert_eq!(labels, ["load +0.8 kg", "push box x", "fault left_j3"]);
}

#[test]
fn mcap_rotates_within_its_size_bound_and_the_parts_read_as_one_run() {
    let dir = scratch("rotate");
    // The daemon's smallest `telemetry.max_file_bytes`, with the simulation's widest schema.
    let bound = 64 * 1024;
    let (schema, files) = record_mcap(&dir, bound, 2000);
    assert!(files.len() >= 3, "{} parts", files.len());
    for f in &files {
        let len = std::fs::metadata(f).unwrap().len();
        assert!(len <= bound, "{} is {len} bytes > {bound}", f.display());
        let bytes = std::fs::read(f).unwrap();
        assert!(
            mcap::Summary::read(&bytes).unwrap().is_some(),
            "closed with a summary"
        );
    }
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(
        names[0].starts_with("clampd-20261214T105606Z-0000"),
        "{names:?}"
    );
    assert!(names.iter().all(|n| n.ends_with(".mcap")));
    let run = read_parts(&files).expect("read parts");
    assert_eq!(run.rows(), 2000);
    assert!(run.is_complete());
    for (r, t) in run.time().iter().enumerate() {
        assert_eq!(*t, row(&schema, r)[0], "contiguous rows across parts");
    }
}

#[test]
fn a_cut_mcap_reads_up_to_its_last_complete_row_or_errors_by_name() {
    let dir = scratch("cut");
    let (_, files) = record_mcap(&dir, 64 << 20, 300);
    let bytes = std::fs::read(&files[0]).unwrap();
    // Cut in the footer: every row is there, the file is not complete.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 20]).unwrap();
    let t = read_path(&cut).expect("the data section is whole");
    assert!(!t.is_complete());
    assert_eq!(t.rows(), 300);
    // Cut in the data section (a killed recorder): the rows before the cut, as a prefix.
    let half = dir.join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    let t = read_path(&half).expect("a prefix reads");
    assert!(!t.is_complete());
    assert!(t.rows() < 300, "{} rows", t.rows());
    for (r, x) in t.time().iter().enumerate() {
        assert_eq!(*x, r as f64 * 0.001);
    }
    // Cut anywhere or with a byte flipped: a prefix of the rows or a named error, never a panic.
    let probe = dir.join("probe.mcap");
    // Densely over the header and the first chunk (where a flipped byte once made the `mcap`
    // crate's flattening reader reserve 8 EB and abort), sparsely over the rest.
    let dense = (8..bytes.len().min(4000)).step_by(7);
    for at in dense.chain((4000..bytes.len()).step_by(bytes.len() / 40)) {
        std::fs::write(&probe, &bytes[..at]).unwrap();
        match read_path(&probe) {
            Ok(t) => assert!(t.rows() <= 300),
            Err(e) => assert!(e.to_string().contains("probe.mcap"), "{e}"),
        }
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x5a;
        std::fs::write(&probe, &flipped).unwrap();
        if let Err(e) = read_path(&probe) {
            assert!(e.to_string().contains("probe.mcap"), "{e}");
        }
    }
    // Only the magic: a named error, no panic.
    let stub = dir.join("stub.mcap");
    std::fs::write(&stub, &bytes[..8]).unwrap();
    let e = read_path(&stub).expect_err("no metadata");
    assert!(e.to_string().contains("stub.mcap"), "{e}");
}

#[test]
fn plots_of_the_mcap_and_the_csv_of_one_run_are_identical() {
    let dir = scratch("plots");
    let schema = Schema::clampd(true);
    let csv = dir.join("run.csv");
    let mcap_path = dir.join("run.mcap");
    // The writer the simulation's `--telemetry FILE` uses: the format by the extension.
    let mut c = FileWriter::create(&csv, &schema, &meta()).unwrap();
    let mut m = FileWriter::create(&mcap_path, &schema, &meta()).unwrap();
    for r in 0..400 {
        let mut v = row(&schema, r);
        // A squeeze that rises and a joint that nears its limit.
        v[schema.index_of("squeeze").unwrap()] = (r as f64 * 0.05).min(15.0);
        v[schema.index_of("squeeze_target").unwrap()] = 15.0;
        v[schema.index_of("q_left_j6").unwrap()] = 0.5 + r as f64 * 0.0005;
        c.write_row(&v).unwrap();
        m.write_row(&v).unwrap();
    }
    c.finish().unwrap();
    m.finish().unwrap();
    let opts = clampd::plot::PlotOptions {
        width: 640,
        height: 400,
    };
    let (out_csv, out_mcap) = (dir.join("csv"), dir.join("mcap"));
    let a = clampd::plot::plot_file(&csv, &out_csv, &opts).expect("plot csv");
    let b = clampd::plot::plot_file(&mcap_path, &out_mcap, &opts).expect("plot mcap");
    assert_eq!(a.written.len(), 3, "{:?}", a.skipped);
    assert_eq!(a.written.len(), b.written.len());
    assert!(clampd::telemetry::is_mcap(
        &std::fs::read(&mcap_path).unwrap()
    ));
    assert!(std::fs::read(&csv).unwrap().starts_with(b"t[s],"));
    for (fa, fb) in a.written.iter().zip(&b.written) {
        assert_eq!(fa.file_name(), fb.file_name());
        let (x, y) = (std::fs::read(fa).unwrap(), std::fs::read(fb).unwrap());
        assert!(x == y, "{} differs between CSV and MCAP", fa.display());
    }
}

/// python `mcap` and `jsonschema` (PyPI; `scripts/test.sh` installs them) open a recording, check
/// channels, schemas and one row's messages, and validate messages against their channels' JSON
/// schemas: an independent reader of the file and of the schemas.
#[test]
fn python_mcap_reads_the_recording() {
    let dir = scratch("python");
    let (schema, files) = record_mcap(&dir, 64 << 20, 200);
    let r = row(&schema, 42);
    let expect = serde_json::json!({
        "row": 42,
        "q_left_j6": r[schema.index_of("q_left_j6").unwrap()],
        "wrench_left_raw_tz": r[schema.index_of("wrench_left_raw_tz").unwrap()],
        "squeeze": r[schema.index_of("squeeze").unwrap()],
        "rows": 200,
    });
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_independent_reader.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(&files[0])
        .arg(expect.to_string())
        .output()
        .expect("run python3 (it must be installed)");
    assert!(
        out.status.success(),
        "python mcap reader failed ({}):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ok: 10 channels"), "{stdout}");
    // The first message of the 9 channels with messages, and row 42's messages on the 8 row
    // channels (its /events message, if any, is not row 42's).
    assert!(
        stdout.contains("ok: 17 messages valid against their JSON schemas"),
        "{stdout}"
    );
}

/// `export` converts a read run into the other format: an MCAP recording becomes a CSV with its
/// sidecar (the export for pandas and spreadsheets) and back, rows, columns and events kept.
#[test]
fn an_mcap_recording_exports_to_csv_and_back_with_its_rows_and_events() {
    let dir = scratch("export");
    let (schema, files) = record_mcap(&dir, 64 << 20, 250);
    let run = read_path(&files[0]).expect("mcap");
    let csv = dir.join("export.csv");
    clampd::telemetry::export(&run, &csv).expect("export csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().next(), Some(schema.header_line().as_str()));
    let back = read_path(&csv).expect("csv");
    let again = dir.join("again.mcap");
    clampd::telemetry::export(&back, &again).expect("export mcap");
    let again = read_path(&again).expect("mcap again");
    for t in [&back, &again] {
        assert!(t.is_complete());
        assert_eq!(t.schema(), &schema);
        assert_eq!(t.rows(), 250);
        assert_eq!(t.events(), run.events());
        assert_eq!(t.metadata().start_time, run.metadata().start_time);
        for c in schema.columns() {
            assert_eq!(t.require(c.name()).unwrap(), run.require(c.name()).unwrap());
        }
    }
}

/// `clampd-plot --export FILE`: the field engineer's conversion of a rotated MCAP recording (its
/// parts, in order) into one CSV with its sidecar, every row and column kept; plotting options
/// with it, or a run report among its inputs, are usage errors (exit 2).
#[test]
fn clampd_plot_exports_the_parts_of_a_recording_into_one_csv() {
    let dir = scratch("cli-export");
    let (schema, files) = record_mcap(&dir, 64 << 10, 600);
    assert!(files.len() > 1, "rotated into {} parts", files.len());
    let csv = dir.join("all.csv");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_clampd-plot"))
        .args(&files)
        .arg("--export")
        .arg(&csv)
        .output()
        .expect("run clampd-plot");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("(600 rows)"));
    let run = read_parts(&files).expect("mcap parts");
    let back = read_path(&csv).expect("csv");
    assert_eq!(back.schema(), &schema);
    assert_eq!(back.rows(), 600);
    assert_eq!(back.events(), run.events());
    for c in schema.columns() {
        assert_eq!(
            back.require(c.name()).unwrap(),
            run.require(c.name()).unwrap()
        );
    }
    for args in [
        vec!["--export", "x.csv", "--out", "figs"],
        vec!["--export", "x.csv", "--size", "800x600"],
        vec!["report.json", "--export", "x.csv"],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_clampd-plot"))
            .arg(&files[0])
            .args(&args)
            .current_dir(&dir)
            .output()
            .expect("run clampd-plot");
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The size bound rests on `row_bytes_max`: a row of the longest values (24 characters each, the
/// largest stamp) grows the file's worst case by no more than it.
#[test]
fn the_longest_row_fits_the_row_bound_the_rotation_uses() {
    let schema = Schema::clampd(true);
    let mut w = McapWriter::new(
        std::io::Cursor::new(Vec::new()),
        "mem.mcap",
        &schema,
        &meta(),
        0,
        1 << 30,
    )
    .unwrap();
    let mut worst = vec![-2.225_073_858_507_201_4e-308; schema.len()];
    worst[0] = f64::MAX;
    let before = w.worst_case_bytes();
    w.write_row(&worst).unwrap();
    let grown = w.worst_case_bytes() - before;
    assert!(
        grown <= w.row_bytes_max(),
        "{grown} > {}",
        w.row_bytes_max()
    );
    // And not absurdly above it: the bound is measured, not guessed.
    assert!(
        w.row_bytes_max() < grown + grown / 50 + 256,
        "{} vs {grown}",
        w.row_bytes_max()
    );
}
