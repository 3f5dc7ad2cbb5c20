//! The pad–box contact patch on its own (kinematic pads, free box, no gravity): stick–slip friction,
//! torsional friction and the centre-of-pressure limit emerge from the point contacts as the models say.

use nalgebra::{Isometry3, Vector3, Vector6};
use vcan_tests::physics::{BoxParams, ContactParams, PadContact, RigidBox, pad_targets_for_box};

const DT: f64 = 1e-4;

struct Rig {
    body: RigidBox,
    pads: Vec<(Isometry3<f64>, PadContact)>,
}

impl Rig {
    /// Box at the origin, `n_pads` pads (left first) pressed `pen` into its ±y faces.
    fn new(n_pads: usize, pen: f64) -> Self {
        let params = BoxParams::default();
        let pose = Isometry3::identity();
        let body = RigidBox::new(&params, &pose).expect("box");
        let targets = pad_targets_for_box(&pose, &params.size, -pen);
        let pads = (0..n_pads)
            .map(|k| {
                (
                    targets[k],
                    PadContact::new(&ContactParams::default()).expect("contact"),
                )
            })
            .collect();
        Self { body, pads }
    }

    /// Steps `seconds` with `ext(body)` applied each step; returns the last patch wrenches on the pads.
    fn run(&mut self, seconds: f64, mut ext: impl FnMut(&mut RigidBox)) -> Vec<Vector6<f64>> {
        let steps = (seconds / DT).round() as usize;
        let mut last = vec![Vector6::zeros(); self.pads.len()];
        for _ in 0..steps {
            self.body.clear_forces();
            for (k, (pose, patch)) in self.pads.iter_mut().enumerate() {
                last[k] = patch
                    .evaluate(pose, &Vector6::zeros(), &mut self.body)
                    .on_pad;
            }
            ext(&mut self.body);
            self.body.step(DT, &Vector3::zeros());
        }
        last
    }
}

const SQUEEZE: f64 = 20.0;

fn squeezed_rig() -> Rig {
    let c = ContactParams::default();
    let pen = SQUEEZE / c.normal_stiffness;
    let mut rig = Rig::new(2, pen);
    let w = rig.run(0.05, |_| {});
    // the box pushes the left pad (on its +y face) towards +y
    let normal = w[0][4];
    assert!(
        (normal - SQUEEZE).abs() < 0.05,
        "squeeze {normal} N, expected {SQUEEZE}"
    );
    rig
}

fn tangential_displacement_after(load_factor: f64, seconds: f64) -> (f64, f64) {
    let mu = ContactParams::default().mu;
    let mut rig = squeezed_rig();
    let z0 = rig.body.com_world().z;
    let f = load_factor * 2.0 * mu * SQUEEZE;
    rig.run(seconds, |b| {
        let c = b.com_world();
        b.apply_force_at(&c, &Vector3::new(0.0, 0.0, f));
    });
    let slip = rig.pads[0].1.slip_distance();
    (rig.body.com_world().z - z0, slip)
}

#[test]
fn box_sticks_below_mu_n_and_slides_above() {
    // two pads, each squeezing 20 N: the clamp holds a tangential load up to 2 μ N
    let (stick, stick_slip) = tangential_displacement_after(0.95, 0.2);
    assert!(
        stick.abs() < 2e-4,
        "below the friction limit the box moved {stick} m"
    );
    assert!(
        stick_slip < 2e-4,
        "below the friction limit the patch slid {stick_slip} m"
    );
    let (slide, slide_slip) = tangential_displacement_after(1.05, 0.2);
    // excess force 0.05·2μN = 0.4 N on 0.4 kg: ≈ 1 m/s² → ≈ 2 cm in 0.2 s
    assert!(
        slide > 0.01,
        "above the friction limit the box moved only {slide} m"
    );
    assert!(
        slide_slip > 0.01,
        "above the friction limit the patch slid only {slide_slip} m"
    );
}

#[test]
fn sliding_box_feels_exactly_the_coulomb_force() {
    let mu = ContactParams::default().mu;
    let mut rig = squeezed_rig();
    let f = 1.5 * 2.0 * mu * SQUEEZE;
    let w = rig.run(0.05, |b| {
        let c = b.com_world();
        b.apply_force_at(&c, &Vector3::new(0.0, 0.0, f));
    });
    // while sliding, each pad carries exactly μ·f_n tangentially
    for wk in &w {
        let ft = wk[5].abs();
        let fnorm = wk[4].abs();
        assert!(
            (ft - mu * fnorm).abs() < 1e-3 * fnorm,
            "tangential {ft} N vs μ f_n = {} N",
            mu * fnorm
        );
    }
}

fn rotation_after(torsion_factor: f64, seconds: f64) -> f64 {
    let lambda = ContactParams::default().torsion_lambda;
    let mut rig = squeezed_rig();
    let m = torsion_factor * 2.0 * lambda * SQUEEZE;
    rig.run(seconds, |b| b.apply_moment(&Vector3::new(0.0, m, 0.0)));
    let r = rig.body.pose().rotation;
    r.scaled_axis().y
}

#[test]
fn box_rotates_only_when_torsion_exceeds_the_patch_friction() {
    // about the pad normal each patch holds λ f_n (grid points μ·r̄ plus the centre element)
    let small = rotation_after(0.95, 0.2);
    assert!(
        small.abs() < 0.01,
        "below the torsion limit the box turned {small} rad"
    );
    let large = rotation_after(1.1, 0.2);
    assert!(
        large > 0.05,
        "above the torsion limit the box turned only {large} rad"
    );
}

/// One pad, the box pushed onto it by `force` N whose line of action is offset `e` along the pad's z
/// (a force through the centre of mass plus the moment of the offset, so the demanded centre of
/// pressure stays at `e` whatever the box's tilt).
fn push_at_offset(e: f64, seconds: f64) -> (f64, f64, usize) {
    let mut rig = Rig::new(1, 0.0);
    let mut step = 0usize;
    let w = rig.run(seconds, |b| {
        // ramp the load up over 50 ms (quasi-static), then hold it
        step += 1;
        let force = 20.0 * (step as f64 * DT / 0.05).min(1.0);
        let c = b.com_world();
        b.apply_force_at(&c, &Vector3::new(0.0, force, 0.0));
        b.apply_moment(&Vector3::new(-e * force, 0.0, 0.0));
    });
    let pad = rig.pads[0].0;
    let m = pad
        .rotation
        .inverse_transform_vector(&Vector3::new(w[0][0], w[0][1], w[0][2]));
    let f = pad
        .rotation
        .inverse_transform_vector(&Vector3::new(w[0][3], w[0][4], w[0][5]));
    // centre of pressure along the pad's z: m_y = z f_x (force on the pad along the pad's −x)
    let cop_z = m.y / f.x;
    let tilt = rig.body.pose().rotation.scaled_axis().x.abs();
    let active = {
        let mut probe = rig.pads[0].1.clone();
        let mut b = rig.body.clone();
        probe
            .evaluate(&pad, &Vector6::zeros(), &mut b)
            .active_points
    };
    (cop_z, tilt, active)
}

#[test]
fn centre_of_pressure_follows_the_load_inside_the_pad_and_the_box_tips_beyond_its_edge() {
    let half = ContactParams::default().pad_size[1] / 2.0;
    // mean over the last 0.4 s of 1 s (the lightly damped rolling mode of a free box decays slowly)
    let samples: Vec<_> = (0..8)
        .map(|k| push_at_offset(0.8 * half, 0.6 + 0.05 * k as f64))
        .collect();
    let cop = samples.iter().map(|s| s.0).sum::<f64>() / samples.len() as f64;
    let tilt = samples.iter().map(|s| s.1).fold(0.0, f64::max);
    let active = samples.iter().map(|s| s.2).min().unwrap_or(0);
    assert!(
        (cop - 0.8 * half).abs() < 1e-3,
        "mean COP {cop} m, load line at {} m",
        0.8 * half
    );
    assert!(
        tilt < 0.03,
        "inside the pad the box should rest, tilted {tilt} rad"
    );
    // a linear spring bed keeps all rows only while the COP is within 2/3 of the half size: the far
    // row lifts, the middle and near rows carry the load
    assert!(
        active >= 6,
        "inside the pad at least two rows stay in contact, {active} points did"
    );
    let (_, tilt, active) = push_at_offset(1.2 * half, 0.3);
    assert!(
        tilt > 0.1,
        "beyond the pad edge the box must tip, tilted only {tilt} rad"
    );
    assert!(
        active <= 3,
        "tipping leaves at most the edge row in contact, {active} points are"
    );
}

#[test]
fn squeeze_of_50_newtons_penetrates_less_than_a_millimetre() {
    let c = ContactParams::default();
    let pen = 50.0 / c.normal_stiffness;
    assert!(pen < 1e-3, "50 N squeeze penetrates {pen} m");
    let mut rig = Rig::new(2, pen);
    let w = rig.run(0.05, |_| {});
    assert!((w[0].fixed_rows::<3>(3).norm() - 50.0).abs() < 0.1);
}
