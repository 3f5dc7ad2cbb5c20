//! Joint limits that hold for the *true* joint (issue 14, item 6), in closed loop: the daemon's
//! engine against the emulated robot, whose drives are position servos of finite stiffness
//! (`vcan_tests::physics::drive`, no gravity feed-forward). Under a load torque τ a servo settles
//! τ / k away from its target, so a target kept exactly on the limit (eq. 14–15) leaves the true
//! joint beyond it whenever the load pushes outward; the controller's bounds allow for the
//! predicted deflection (`servo.stiffness`, `docs/controller.md`, "Bounds").
//!
//! Every case starts from the paper's joint-limit experiment (`config/scenarios/left_arm_push.toml`:
//! box clamped, 80 N on the left elbow from 4.5 s to 7.5 s drives the self-motion until the joint
//! under test stops at its limit, `position_margin = 0`) and adds a second push at another place
//! on the arm, in the direction that loads the joint under test towards its limit: distal (on the
//! flange, on the pad, off the pad centre, beyond the joint) or mid-arm, sized to a fraction of the
//! joint's rated torque up to 1, and starting with the elbow push or once the joint already sits at
//! its limit. The acceptance is the emulator's ground truth of every cycle: the true joint never
//! goes beyond its limit by more than 0.1 mrad, and it does reach the limit (within 2 mrad).
//!
//! Rated torque: the drive's rated current (`rated_current_ma`, 0x6075) × torque constant × gear
//! ratio × efficiency of the shipped configuration, capped at the URDF effort: 14.0 N·m for
//! j5–j7 (effort 20, 20, 10 N·m: j7 10), 44.9 N·m for j1–j4.
//!
//! Left j6 is tested at its URDF upper limit (0.8 rad). A second joint, left j1, is tested at a
//! lower limit: the self-motion of the elbow push moves j1 from −1.94 rad down to −2.05 rad, so a
//! copy of the URDF with left j1's lower limit at −2.0 rad (both the controller and the emulator
//! use it, end stop included) makes it the joint that stops the self-motion.

use std::path::{Path, PathBuf};

use clampd::config::Config;
use nalgebra::{SMatrix, Vector3};
use vcan_tests::scenario::{Event, EventKind, Scenario};
use vcan_tests::sim::Simulation;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The acceptance: the true joint beyond its limit by at most this, rad.
const EXCEED_TOL: f64 = 1e-4;
/// "Reached": the true joint comes this close to its limit, rad.
const REACH_TOL: f64 = 2e-3;

/// The limit a case drives a joint to.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Side {
    Upper,
    Lower,
}

#[derive(Debug, Clone)]
struct Case {
    /// Joint index (left arm: 0..7).
    joint: usize,
    side: Side,
    /// Where the second push acts.
    link: &'static str,
    point: [f64; 3],
    /// Torque of the second push on the joint under test, as a fraction of its rated torque; for
    /// a point proximal to the joint (no torque on it), the force in N along the elbow push.
    size: f64,
    /// Start of the second push (s); it ends with the elbow push at 7.5 s.
    at: f64,
    /// True servo stiffness / the configured one (`mismatch.servo_stiffness_scale`).
    stiffness_scale: f64,
}

#[derive(Debug)]
struct Outcome {
    /// Largest excess of the true joint beyond the limit over the run (rad; negative: inside).
    excess: f64,
    /// Largest excess of the true position of any *other* joint beyond its URDF limits (rad).
    others: f64,
    /// Push force (N) and its torque on the joint under test at the start posture (N·m).
    force_n: f64,
    torque_nm: f64,
    /// Largest outward deflection true − target of the joint under test (rad).
    deflection: f64,
    /// Whether both pads still press at the end.
    held: bool,
}

fn config(urdf: &Path) -> Config {
    let mut cfg = vcan_tests::sim::shipped_config().expect("shipped configuration is valid");
    cfg.urdf = urdf.to_path_buf();
    cfg
}

fn base() -> Scenario {
    Scenario::from_file(Path::new(REPO).join("config/scenarios/left_arm_push.toml"))
        .expect("shipped scenario is valid")
}

fn shipped_urdf() -> PathBuf {
    Path::new(REPO).join("config/robot/dual_arm.urdf")
}

/// A copy of the URDF with `joint`'s lower limit at `lower` (rad), in a temporary file.
fn urdf_with_lower_limit(joint: &str, lower: f64) -> PathBuf {
    let text = std::fs::read_to_string(shipped_urdf()).expect("URDF reads");
    let start = text
        .find(&format!("<joint name=\"{joint}\""))
        .expect("joint in URDF");
    let at =
        start + text[start..].find("<limit lower=\"").expect("limit") + "<limit lower=\"".len();
    let end = at + text[at..].find('"').expect("closing quote");
    let edited = format!("{}{lower}{}", &text[..at], &text[end..]);
    let path =
        std::env::temp_dir().join(format!("clampd_jlimit_{joint}_{}.urdf", std::process::id()));
    std::fs::write(&path, edited).expect("temporary URDF written");
    path
}

/// Rated torque of joint `j` (N·m): rated current × k_t × N × η, capped at the URDF effort.
fn rated_torque(cfg: &Config, name: &str, effort: f64) -> f64 {
    let jc = cfg
        .joint
        .iter()
        .find(|c| c.name == name)
        .expect("joint configured");
    let t = f64::from(jc.rated_current_ma) / 1000.0
        * jc.torque_constant_nm_per_a
        * jc.gear_ratio
        * jc.efficiency;
    t.min(effort)
}

fn run_case(urdf: &Path, c: &Case) -> Outcome {
    let cfg = config(urdf);
    let mut s = base();
    s.mismatch.servo_stiffness_scale = c.stiffness_scale;
    // The direction: the largest torque on the joint towards its limit per newton, from the
    // point Jacobian at the start posture (the model is the controller's, the URDF's).
    let probe = Simulation::new(&cfg, &s).expect("simulation starts up");
    let q0 = probe.emulator().truth().q;
    let model = probe.engine().controller().model();
    let name = model.joint_names()[c.joint].clone();
    let lim = model.limits().clone();
    let limit = match c.side {
        Side::Upper => lim.upper[c.joint],
        Side::Lower => lim.lower[c.joint],
    };
    let rated = rated_torque(&cfg, &name, lim.effort[c.joint]);
    let mut data = model.new_data();
    model.update_kinematics(&mut data, &q0);
    let frame = model.frame(c.link).expect("link in the model");
    let mut jac = SMatrix::<f64, 6, 14>::zeros();
    model.point_jacobian(&data, frame, &Vector3::from(c.point), &mut jac);
    let sign = if c.side == Side::Upper { 1.0 } else { -1.0 };
    let col = Vector3::new(jac[(3, c.joint)], jac[(4, c.joint)], jac[(5, c.joint)]) * sign;
    let force = if col.norm() > 1e-6 {
        col / col.norm() * (c.size * rated / col.norm())
    } else {
        Vector3::new(-1.0, -1.0, 0.0).normalize() * c.size
    };
    let torque = sign
        * (0..3)
            .map(|r| jac[(3 + r, c.joint)] * force[r])
            .sum::<f64>();
    drop(probe);
    s.events.push(Event {
        at: c.at,
        until: Some(7.5),
        kind: EventKind::LinkForce {
            link: c.link.into(),
            point: c.point,
            force: [force.x, force.y, force.z],
        },
    });
    s.events.sort_by(|a, b| a.at.total_cmp(&b.at));
    let mut sim = Simulation::new(&cfg, &s).expect("simulation starts up");
    let (lower, upper) = (lim.lower, lim.upper);
    let mut excess = f64::NEG_INFINITY;
    let mut others: f64 = 0.0;
    let mut deflection: f64 = 0.0;
    let cycles = (s.duration * 1000.0).round() as u64;
    sim.run_cycles_with(cycles, |sim| {
        let tr = sim.emulator().truth();
        let target = sim.engine().output().q_target;
        let q = tr.q[c.joint];
        excess = excess.max(match c.side {
            Side::Upper => q - limit,
            Side::Lower => limit - q,
        });
        deflection = deflection.max(sign * (q - target[c.joint]));
        for j in (0..14).filter(|j| *j != c.joint) {
            others = others.max(tr.q[j] - upper[j]).max(lower[j] - tr.q[j]);
        }
    })
    .expect("simulation runs");
    let held = sim.emulator().truth().normal_force.iter().all(|f| *f > 1.0);
    Outcome {
        excess,
        others,
        force_n: force.norm(),
        torque_nm: torque,
        deflection,
        held,
    }
}

/// Runs every case, prints a table, and checks the acceptance on all of them (every failure is
/// listed, not only the first).
fn check(urdf: &Path, cases: &[Case]) {
    check_with(urdf, cases, |_, _| EXCEED_TOL);
}

/// [`check`] with a per-case tolerance on the excess, from the case and its outcome.
fn check_with(urdf: &Path, cases: &[Case], tol: impl Fn(&Case, &Outcome) -> f64) {
    let mut failures = Vec::new();
    println!(
        "joint side  link        point            size  at    force N  torque N·m  max defl mrad  excess mrad  held"
    );
    for c in cases {
        let o = run_case(urdf, c);
        println!(
            "j{} {:?} {:<11} {:<16} {:>5.2} {:>4.1} {:>8.1} {:>10.2} {:>13.3} {:>12.4}  {}  k x{}",
            c.joint + 1,
            c.side,
            c.link,
            format!("{:?}", c.point),
            c.size,
            c.at,
            o.force_n,
            o.torque_nm,
            o.deflection * 1e3,
            o.excess * 1e3,
            o.held,
            c.stiffness_scale
        );
        let t = tol(c, &o);
        if o.excess > t {
            failures.push(format!(
                "{c:?}: true joint {:.4} mrad beyond its limit (tolerance {:.4} mrad)",
                o.excess * 1e3,
                t * 1e3
            ));
        }
        if o.excess < -REACH_TOL {
            failures.push(format!(
                "{c:?}: the true joint stays {:.4} mrad inside its limit (not reached)",
                -o.excess * 1e3
            ));
        }
        if o.others > EXCEED_TOL {
            failures.push(format!(
                "{c:?}: another joint {:.4} mrad beyond its limit",
                o.others * 1e3
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn grid(joint: usize, side: Side, places: &[(&'static str, [f64; 3])], sizes: &[f64]) -> Vec<Case> {
    let mut v = Vec::new();
    for &(link, point) in places {
        for &size in sizes {
            for at in [4.5, 6.0] {
                v.push(Case {
                    joint,
                    side,
                    link,
                    point,
                    size,
                    at,
                    stiffness_scale: 1.0,
                });
            }
        }
    }
    v
}

#[test]
fn distal_pushes_up_to_the_rated_torque_leave_the_true_joint_6_within_0_1_mrad_of_its_upper_limit()
{
    let places = [
        ("left_link7", [0.0, 0.0, 0.0]),
        ("left_pad", [0.0, 0.0, 0.0]),
        ("left_pad", [0.0, 0.03, 0.0]),
    ];
    check(
        &shipped_urdf(),
        &grid(5, Side::Upper, &places, &[0.3, 0.6, 1.0]),
    );
}

#[test]
fn mid_arm_pushes_leave_the_true_joint_6_within_0_1_mrad_of_its_upper_limit() {
    // Proximal to j6: no torque on it; the size is the force (N) along the elbow push.
    let places = [
        ("left_link5", [0.0, 0.0, 0.0]),
        ("left_link4", [0.0, 0.0, -0.05]),
    ];
    check(
        &shipped_urdf(),
        &grid(5, Side::Upper, &places, &[40.0, 80.0]),
    );
}

#[test]
fn pushes_up_to_the_rated_torque_leave_the_true_joint_1_within_0_1_mrad_of_a_lower_limit() {
    let urdf = urdf_with_lower_limit("left_j1", -2.0);
    let places = [
        ("left_link4", [0.0, 0.0, 0.0]),
        ("left_link5", [0.0, 0.03, 0.0]),
        ("left_link7", [0.0, 0.0, 0.0]),
    ];
    let cases = grid(0, Side::Lower, &places, &[0.3, 0.6, 1.0]);
    check(&urdf, &cases);
    let _ = std::fs::remove_file(&urdf);
}

/// The prediction is only as good as the configured stiffness: with true servos s times as stiff
/// as `servo.stiffness` says, the true deflection δ is the predicted one over s, and the bound misses
/// by at most (1 − s) δ for s < 1 (softer servos); stiffer ones (s > 1) keep the joint further
/// inside. The excess stays within that (plus the 0.1 mrad of the matched case), so a configured
/// stiffness should be the softest plausible one.
#[test]
fn a_stiffness_error_shifts_the_true_joint_by_the_deflection_it_mispredicts() {
    let mut cases = Vec::new();
    for stiffness_scale in [0.9, 0.95, 1.1] {
        for (link, point) in [("left_pad", [0.0, 0.0, 0.0]), ("left_link7", [0.0; 3])] {
            cases.push(Case {
                joint: 5,
                side: Side::Upper,
                link,
                point,
                size: 0.6,
                at: 4.5,
                stiffness_scale,
            });
        }
    }
    check_with(&shipped_urdf(), &cases, |c, o| {
        let miss = (1.0 - c.stiffness_scale).max(0.0) * o.deflection;
        miss * 1.1 + EXCEED_TOL
    });
}
