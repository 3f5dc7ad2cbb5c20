//! Every invocation of the four binaries that the systemd unit, the README, the docs and the test
//! rigs write down parses with the binary's command line (`clampd::cli`, `vcan_tests::cli`): a
//! renamed or removed option, or a positional form that no longer parses, fails here, naming the
//! file and the line.

use std::path::{Path, PathBuf};

use clap::Parser;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

const PROGRAMS: [&str; 4] = ["clampd", "clampd-plot", "clampd-sim", "clampd-emu"];

/// Text that names a program but is not an invocation of it.
const NOT_INVOCATIONS: &[&str] = &[
    // The F/T sensor's CANopen device name (docs/ft_sensor.md).
    "clampd FT6",
];

/// Placeholders of the docs and the values that stand for them.
const PLACEHOLDERS: &[(&str, &str)] = &[
    ("FILE...", "a.csv"),
    ("FILE", "f.toml"),
    ("F", "f.toml"),
    ("SCENARIO.toml", "s.toml"),
    ("DIR", "d"),
    ("X", "0.5"),
    ("KG", "1.5"),
    ("SHELL", "bash"),
];

/// One invocation found: where, the program, its arguments.
#[derive(Debug)]
struct Invocation {
    origin: String,
    program: &'static str,
    args: Vec<String>,
    /// Named in prose (an inline code span: "`clampd ctl squeeze`", "`clampd run --pace`"): it may
    /// leave out a required argument, subcommand or the value of its last option, but whatever it
    /// names must exist and its values parse.
    mention: bool,
}

/// `words` (a command line split at white space) as an invocation, if it starts with one of the
/// programs (bare, with a path, or as `cargo run … --bin NAME -- ARGS`).
fn invocation(origin: &str, words: &[&str]) -> Option<Invocation> {
    // The shell's redirections and command separators end the command line.
    let end = words
        .iter()
        .position(|w| matches!(*w, ">" | ">>" | "<" | "|" | "||" | "&&" | ";" | "&"))
        .unwrap_or(words.len());
    let words = &words[..end];
    let (program, rest) = if let Some(i) = words.iter().position(|w| *w == "--bin") {
        let name = words.get(i + 1)?;
        let program = PROGRAMS.iter().find(|p| *p == name)?;
        let rest = match words.iter().position(|w| *w == "--") {
            Some(j) if j > i => &words[j + 1..],
            _ => return None, // a build, not a run
        };
        (*program, rest)
    } else {
        let first = words.first()?;
        let base = first.rsplit('/').next()?;
        (*PROGRAMS.iter().find(|p| **p == base)?, &words[1..])
    };
    let line = std::iter::once(program)
        .chain(rest.iter().copied())
        .collect::<Vec<_>>()
        .join(" ");
    if NOT_INVOCATIONS.contains(&line.as_str()) {
        return None;
    }
    let args: Vec<String> = rest
        .iter()
        .map(|w| {
            PLACEHOLDERS
                .iter()
                .find(|(p, _)| p == w)
                .map_or_else(|| w.to_string(), |(_, v)| v.to_string())
        })
        .collect();
    // A synopsis (`[--grid small|full]`, `<status | clamp …>`) is not an invocation.
    let synopsis = args
        .iter()
        .any(|a| a.contains(['[', ']', '|', '<', '>', '…']) || a.contains("..."));
    (!synopsis).then(|| Invocation {
        origin: origin.to_owned(),
        program,
        args,
        mention: false,
    })
}

/// The invocations in a Markdown file: inline code spans, and the lines of fenced code blocks
/// (`# comments` cut, `\` continuations joined).
fn markdown(path: &Path) -> Vec<Invocation> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let name = path
        .strip_prefix(REPO)
        .unwrap_or(path)
        .display()
        .to_string();
    let mut out = Vec::new();
    let mut fenced = false;
    let mut pending = String::new();
    for (n, line) in text.lines().enumerate() {
        let origin = format!("{name}:{}", n + 1);
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            let code = line.split(" #").next().unwrap_or(line).trim_end();
            if let Some(head) = code.strip_suffix('\\') {
                pending.push_str(head);
                pending.push(' ');
                continue;
            }
            pending.push_str(code);
            let words: Vec<&str> = pending.split_whitespace().collect();
            out.extend(invocation(&origin, &words));
            pending.clear();
            continue;
        }
        for (i, span) in line.split('`').enumerate() {
            if i % 2 == 1 {
                let words: Vec<&str> = span.split_whitespace().collect();
                out.extend(invocation(&origin, &words).map(|i| Invocation { mention: true, ..i }));
            }
        }
    }
    out
}

/// The `Exec*=` lines of the systemd units.
fn units(dir: &Path) -> Vec<Invocation> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).expect("systemd/") {
        let path = entry.expect("entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("service") {
            continue;
        }
        let text = std::fs::read_to_string(&path).expect("unit");
        for (n, line) in text.lines().enumerate() {
            if let Some((key, cmd)) = line.split_once('=')
                && key.starts_with("Exec")
            {
                let words: Vec<&str> = cmd
                    .trim_start_matches(['-', '@', '+', '!'])
                    .split_whitespace()
                    .collect();
                out.extend(invocation(&format!("{}:{}", path.display(), n + 1), &words));
            }
        }
    }
    out
}

/// The command lines the test rigs build (`tests/hil_support/daemon.rs`, `daemon/tests/*.rs`,
/// `tests/sweep.rs`, `tests/sim_cli.rs`), with their values.
const RIGS: &[&str] = &[
    "clampd run --config /tmp/rig/clampd.toml --pace 0.02",
    "clampd run --config /tmp/rig/clampd.toml --pace 0.1",
    "clampd ctl --socket /tmp/rig/ctl.sock status",
    "clampd ctl --socket /tmp/rig/ctl.sock clamp",
    "clampd ctl --socket /tmp/rig/ctl.sock tare-object",
    "clampd ctl --socket /tmp/rig/ctl.sock expect-load 2.4",
    "clampd ctl --socket /tmp/rig/ctl.sock squeeze constant",
    "clampd ctl --socket /tmp/rig/ctl.sock move-object 0.45 -0.02 0.31",
    "clampd check-config --config /tmp/c.toml --skip-files",
    "clampd-emu --config /tmp/rig/emu.toml --truth /tmp/rig/truth.json --scenario s.toml \
     --start-on-signal --fault kind=heartbeat_stop,node=4,at=1,until=3 --watch-from 1.1",
    "clampd-sim sweep --masses 1.6 --mu 0.4 --loadings lifted --constant-squeeze 12 --no-plots \
     --jobs 1 --out /tmp/out",
    "clampd-sim --pace 1 --no-plots --out /tmp/out --decimate 10",
    "clampd-plot run.csv hqp.json --out figs --size 640x360",
];

fn parses(inv: &Invocation) -> Result<(), String> {
    use clap::error::ErrorKind;
    let argv = std::iter::once(inv.program.to_owned()).chain(inv.args.iter().cloned());
    let r = match inv.program {
        "clampd" => clampd::cli::clampd::Cli::try_parse_from(argv)
            .and_then(|c| c.resolve())
            .map(drop),
        "clampd-plot" => clampd::cli::plot::PlotCli::try_parse_from(argv).map(drop),
        "clampd-sim" => vcan_tests::cli::SimCli::try_parse_from(argv).map(drop),
        "clampd-emu" => vcan_tests::cli::EmuCli::try_parse_from(argv).map(drop),
        other => unreachable!("{other}"),
    };
    match r {
        Ok(()) => Ok(()),
        Err(e) if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) => Ok(()),
        Err(e)
            if inv.mention
                && matches!(
                    e.kind(),
                    ErrorKind::MissingRequiredArgument
                        | ErrorKind::MissingSubcommand
                        | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                ) =>
        {
            Ok(())
        }
        // An option named in prose without its value (`clampd run --pace`).
        Err(e)
            if inv.mention
                && e.kind() == ErrorKind::InvalidValue
                && inv.args.last().is_some_and(|a| a.starts_with("--")) =>
        {
            Ok(())
        }
        Err(e) => Err(e.to_string()),
    }
}

#[test]
fn every_documented_and_scripted_invocation_parses() {
    let repo = PathBuf::from(REPO);
    let mut all = units(&repo.join("systemd"));
    let units_found = all.len();
    let mut docs = vec![repo.join("README.md")];
    let mut md: Vec<PathBuf> = std::fs::read_dir(repo.join("docs"))
        .expect("docs/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("md"))
        .collect();
    md.sort();
    docs.extend(md);
    for d in &docs {
        all.extend(markdown(d));
    }
    for (i, line) in RIGS.iter().enumerate() {
        let words: Vec<&str> = line.split_whitespace().collect();
        all.extend(invocation(&format!("rig {i}"), &words));
    }
    assert_eq!(units_found, 1, "the ExecStart of systemd/clampd.service");
    assert!(
        all.iter()
            .any(|i| i.args == ["run", "--config", "/etc/clampd/clampd.toml"]),
        "{all:#?}"
    );
    for p in PROGRAMS {
        let n = all.iter().filter(|i| i.program == p).count();
        assert!(n >= 3, "only {n} invocations of {p} found: {all:#?}");
    }
    let failures: Vec<String> = all
        .iter()
        .filter_map(|i| {
            parses(i).err().map(|e| {
                format!(
                    "{}: `{} {}`: {}",
                    i.origin,
                    i.program,
                    i.args.join(" "),
                    e.lines().next().unwrap_or("")
                )
            })
        })
        .collect();
    println!("{} invocations parsed", all.len());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_wrong_option_in_a_doc_would_be_caught() {
    // The check itself: a misspelt option or a missing value fails to parse.
    for line in [
        "clampd run --confg f.toml",
        "clampd ctl move-object 1 2",
        "clampd-sim --pace 0",
        "clampd-emu --scenario",
        "clampd-plot run.csv",
        "clampd plot",
    ] {
        let words: Vec<&str> = line.split_whitespace().collect();
        let inv = invocation("test", &words).expect("an invocation");
        assert!(parses(&inv).is_err(), "{line} parsed");
    }
}
