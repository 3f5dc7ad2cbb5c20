//! The slip guard (`control::slip`, issue 14) in closed loop against the emulator, with the shipped
//! configuration (modelled μ 0.15, `contact.f_max` 80 N, optimized squeeze):
//!
//! * a grid of boxes on pads of true μ from 0.1 (below the modelled 0.15, where eq. (9) alone
//!   loses every box: the carried load is capped at 2 μ_true f and the optimum never catches up)
//!   to 0.3, lifted off the table at once, lifted gradually and loaded by stacking: every cell is
//!   held (slip ≤ 5 mm), the measured squeeze stays within f_max + 5 %;
//! * μ̂ from the slip onset of a box lifted at μ 0.1 comes within 15 % of the true μ;
//! * a box beyond the capacity in every loading ends with a named fault or a named slip warning,
//!   never silently.
//!
//! On main before the guard (9ee8c10 … 2e98e17) the small grid of `clampd-sim sweep` lost the
//! 0.8 kg box at μ 0.1 lifted and stacked (86 mm, `contact_lost`) and let it slide 49.5 mm in the
//! gradual lift, silently.

use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{SimOptions, Simulation, shipped_config};
use vcan_tests::sweep::{self, CellSpec, Grid, Loading, Outcome, Settings, Squeeze};

fn sweep_grid(grid: &Grid) -> sweep::SweepReport {
    let cfg = shipped_config().expect("shipped configuration");
    let settings = Settings {
        jobs: std::thread::available_parallelism().map_or(2, |n| n.get()),
        squeeze: Squeeze::Optimized,
    };
    sweep::run(
        &cfg,
        std::path::Path::new("config/clampd.toml"),
        grid,
        &settings,
        |_| {},
    )
    .expect("sweep runs")
}

/// The shipped `contact.f_max` (N).
const F_MAX: f64 = 80.0;

/// Why a cell does not count as held within the squeeze limit — not held, slid more than 5 mm,
/// or a measured squeeze above f_max + 5 % — with its outcome, slip, peak, warnings and faults;
/// `None` if it does.
fn not_held(c: &sweep::CellResult) -> Option<String> {
    (c.outcome != Outcome::Held || c.max_slip_mm > 5.0 || c.squeeze_peak_n > 1.05 * F_MAX).then(
        || {
            format!(
                "{}: {:?}, slip {:.2} mm, squeeze peak {:.1} N, {:?} {:?}",
                c.name, c.outcome, c.max_slip_mm, c.squeeze_peak_n, c.warnings, c.faults
            )
        },
    )
}

#[test]
fn boxes_below_and_above_the_modelled_mu_are_held_lifted_gradually_lifted_and_stacked() {
    let r = sweep_grid(&Grid {
        masses: vec![0.4, 0.8],
        mus: vec![0.1, 0.15, 0.2, 0.3],
        loadings: vec![Loading::Lifted, Loading::Gradual, Loading::Stacked],
        // The operator tells the base box's mass (`expect_load`); stacked loads come untold.
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 24);
    let mut bad = Vec::new();
    for c in &r.cells {
        assert!(c.holdable, "{} is within 0.9 of the capacity", c.name);
        bad.extend(not_held(c));
    }
    assert!(bad.is_empty(), "not held: {bad:#?}");
    assert!(r.failures.is_empty(), "{:?}", r.failures);
}

/// Told its mass (the lift is then caught: blind, the squeeze on the table is eq. (9)'s for no
/// load, and since the pads no longer press the box into the table the reflex alone loses this
/// box at μ 0.1 — 87 mm on the full grid, docs/capacity.md), the floor's decay after the lift
/// probes the friction and the onset measures μ̂ (measured: 0.0997, max slip 0.98 mm).
#[test]
fn a_lift_at_mu_0_1_measures_mu_hat_within_15_percent_from_the_slip_onset() {
    let cell = CellSpec {
        loading: Loading::Lifted,
        mass: 0.8,
        mu: 0.1,
        prior: Some(1.0),
        load_delay: 0.0,
    };
    let cfg = shipped_config().expect("shipped configuration");
    let toml = cell.scenario_toml(
        Squeeze::Optimized,
        cfg.controller.object_admittance.max_pose_speed,
    );
    let s = Scenario::from_toml(&toml, "lifted_mu0p10_m0p80").expect("cell scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("simulation starts up");
    let r = sim.run(&SimOptions::default()).expect("runs");
    println!("{}", r.summary());
    assert!(r.held, "held: slip {:.2} mm", r.max_slip_m * 1e3);
    let mu_hat = r.mu_hat_final[0].min(r.mu_hat_final[1]);
    assert!(
        (mu_hat - 0.1).abs() <= 0.015,
        "μ̂ {:?} against the true 0.1 (prior {:.4})",
        r.mu_hat_final,
        0.15 / 0.8
    );
    // Eq. (9) now squeezes for μ_used = s μ̂ < μ_cfg: at least m g / (2 s μ̂) at the end.
    let need = 0.8 * 9.81 / (2.0 * 0.8 * mu_hat);
    assert!(
        r.internal_force_final_n >= 0.97 * need,
        "final squeeze {:.1} N, eq. (9) with μ̂ asks {need:.1} N",
        r.internal_force_final_n
    );
}

/// The table removed at once under boxes of 1.2 to 2.0 kg: the reflex alone lets them slide
/// (measured without the prior: 1.2 kg at μ 0.2 24 mm, 1.6 kg 66 mm) — no squeeze loop of a
/// position-controlled grip rises fast enough (≈ 300 N/s here) to catch a box near the capacity
/// before it has fallen 5 mm. Told the weight before the clamp (`expect_load`), the guard
/// squeezes for it on the table: held, and the prior hands over to the measured load once the
/// pads carry it upwards (no fault). The squeeze sits at f_max before these lifts; its peak
/// stays within f_max + 5 % (item 4 of issue 14; measured 81.3 N). Before the pads stopped
/// pressing the box into the table (a 12.7 N press at 80 N, latched as a negative weight, which
/// made the removal a 52 N step for a 39 N box), 2.0 kg at μ 0.2 slid 6.1 mm and the peak was
/// 84.4 N.
#[test]
fn a_weight_prior_holds_boxes_the_reflex_cannot_catch_when_the_table_goes_at_once() {
    let r = sweep_grid(&Grid {
        masses: vec![1.2, 1.6, 2.0],
        mus: vec![0.2, 0.3],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 6);
    let mut bad = Vec::new();
    for c in &r.cells {
        assert!(c.holdable, "{}", c.name);
        if c.outcome != Outcome::Held || c.squeeze_peak_n > 1.05 * 80.0 || !c.faults.is_empty() {
            bad.push(format!(
                "{}: {:?}, slip {:.1} mm, squeeze peak {:.1} N, {:?} {:?}",
                c.name, c.outcome, c.max_slip_mm, c.squeeze_peak_n, c.warnings, c.faults
            ));
        }
    }
    assert!(bad.is_empty(), "not held: {bad:#?}");
}

/// Heavy boxes lifted off the table at once with the squeeze at f_max: the shock of the removal
/// (measured with μ 2, where nothing slides: the pad load peaks at 1.3–1.5 m g while the squeeze
/// dips to 59–72 N) lets several slide although they are within 0.9 of the static capacity, and
/// a sliding heavy box rings the squeeze at ≈ 110 Hz. Whatever the outcome, a slide of more than
/// 1.5 mm is named (the event fires at an *estimated* 1 mm; 3.2 kg at μ 0.4 slid 1.02 mm with
/// the estimate below 1 mm) — a `slip` warning (the kinetic signature at the limit) or a lost-object fault
/// (on main before the signature, 3.2 kg at μ 0.3 slid 295 mm and 4.8 kg at μ 0.4 277 mm with
/// only `squeeze_limited`).
#[test]
fn heavy_boxes_that_slide_at_f_max_are_named() {
    let r = sweep_grid(&Grid {
        masses: vec![3.2, 4.8],
        mus: vec![0.3, 0.4],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    let mut silent = Vec::new();
    for c in &r.cells {
        let named = c.slip_named();
        if c.max_slip_mm > 1.5 && !named {
            silent.push(format!(
                "{}: slip {:.1} mm, {:?} {:?}",
                c.name, c.max_slip_mm, c.warnings, c.faults
            ));
        }
    }
    assert!(silent.is_empty(), "slid without a name: {silent:#?}");
}

#[test]
fn boxes_beyond_the_capacity_end_with_a_named_fault_or_slip_never_silently() {
    let r = sweep_grid(&Grid {
        masses: vec![2.4],
        mus: vec![0.1],
        loadings: vec![Loading::Lifted, Loading::Gradual, Loading::Stacked],
        prior: None,
        load_delays: vec![0.0],
    });
    for c in &r.cells {
        assert!(!c.holdable, "{}", c.name);
        assert_ne!(c.outcome, Outcome::Held, "{}", c.name);
        let named = c.slip_named();
        assert!(named, "{}: {:?} {:?}", c.name, c.warnings, c.faults);
    }
}

/// Told the mass, a box lifted gradually beyond the capacity stays on the table while the pads
/// slide up along it at a steady ratio and f_max — a slide the pad forces cannot show (before:
/// 30–150 mm, none named, on the told full grid). The guard reads it from the lift: the pads
/// rose while the told load was not carried (`SlipGuard::observe_lift`). Named `slip` within
/// 50 ms of the true slip passing 1 mm (measured on the full grid: 1–20 ms), and not before it
/// started.
#[test]
fn a_told_box_the_pads_slide_up_on_is_named_within_50_ms_of_1_mm() {
    let r = sweep_grid(&Grid {
        masses: vec![4.0, 4.8],
        mus: vec![0.1, 0.2],
        loadings: vec![Loading::Gradual],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 4);
    let mut bad = Vec::new();
    for c in &r.cells {
        assert!(!c.holdable, "{}", c.name);
        let on_time = c
            .slip_named_after_ms
            .is_some_and(|ms| (-20.0..=50.0).contains(&ms));
        if c.max_slip_mm <= 5.0 || !c.warnings.iter().any(|w| w == "slip") || !on_time {
            bad.push(format!(
                "{}: slip {:.1} mm, named after {:?} ms, {:?} {:?}",
                c.name, c.max_slip_mm, c.slip_named_after_ms, c.warnings, c.faults
            ));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

/// Heavy boxes lifted off the table at once, told, at up to 0.82 of the friction capacity with the
/// squeeze at f_max: held (slip ≤ 5 mm; measured 0.02–2.64 mm), and the measured squeeze never
/// rings beyond f_max + 5 % (measured ≤ 80.9 N). On main 173545c three of the four slid (10, 89 and
/// 302 mm, peaks to 92.9 N): the 3.2 kg box at true μ 0.3 (53 % friction margin) slid 302 mm
/// while the squeeze rang 64–88 N at ≈ 125 Hz: eq. (8) answered the box rattling between the
/// pads, eq. (11) the pads' friction, and the literal split of eq. (12) passed the fast F/T
/// content to eq. (13) (docs/controller.md, "High-frequency content in the admittances"). Fails
/// with `object_admittance.inertia` and `internal_admittance.inertia` at 0 (measured: the 3.2 kg
/// box 303 mm).
#[test]
fn heavy_boxes_lifted_at_once_at_f_max_are_held_without_ringing() {
    let r = sweep_grid(&Grid {
        masses: vec![3.2, 4.0],
        mus: vec![0.3, 0.4],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 4);
    let mut bad = Vec::new();
    for c in &r.cells {
        assert!(c.holdable, "{}", c.name);
        bad.extend(not_held(c));
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

/// Told boxes at 0.86–0.89 of the friction capacity, the table removed at once: held (slip ≤ 5 mm;
/// measured 0.2–3.1 mm) with the squeeze inside f_max + 5 %. With eq. (8)'s weight latched only
/// through its 50 ms filter (main d36d5d2) the hands sagged 12 mm under the arriving load, the
/// squeeze dipped 9 % and 5.6 kg at μ 0.4 slid 11.9 mm, 3.9 kg at μ 0.27 8.0 mm; the told weight
/// is now followed as it arrives (`ObjectAdmittance::follow_weight`). The cell beyond 0.9 of the
/// capacity (5.6 kg at μ 0.27) is not judged.
#[test]
fn told_boxes_near_capacity_lifted_at_once_are_held() {
    let r = sweep_grid(&Grid {
        masses: vec![3.9, 5.6],
        mus: vec![0.27, 0.4],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 4);
    let holdable: Vec<_> = r.cells.iter().filter(|c| c.holdable).collect();
    assert_eq!(
        holdable.len(),
        3,
        "{:?}",
        r.cells.iter().map(|c| &c.name).collect::<Vec<_>>()
    );
    let bad: Vec<_> = holdable.iter().filter_map(|c| not_held(c)).collect();
    assert!(bad.is_empty(), "{bad:#?}");
}

/// The timing axis: loads stacked onto a box at true μ 0.1 (below the modelled 0.15) at four
/// moments of the slip guard's decay, told the base box and blind: every cell held (slip ≤ 5 mm).
/// The decay probes the friction edge, and a load that arrives while the box sits there slides —
/// a stacked load cannot show itself in the carried load once friction caps it. On main d36d5d2
/// five of the 16 slid 5.6–87 mm (told delayed 0.4 and 0.8 s, blind 0.4 s); the onsets of
/// a pad that sheds its load at a level ratio (`control::slip`, item 12 of the slip guard in
/// docs/controller.md) now find the edge before the load comes (measured: ≤ 0.5 mm in all 16).
#[test]
fn loads_stacked_at_any_moment_of_the_decay_at_mu_below_the_model_are_held() {
    let mut bad = Vec::new();
    for prior in [Some(1.0), None] {
        let r = sweep_grid(&Grid {
            masses: vec![0.8, 1.2],
            mus: vec![0.1],
            loadings: vec![Loading::Stacked],
            prior,
            load_delays: vec![0.0, 0.4, 0.8, 1.2],
        });
        assert_eq!(r.cells.len(), 8);
        for c in &r.cells {
            assert!(c.holdable, "{}", c.name);
            bad.extend(not_held(c).map(|why| format!("prior {prior:?}: {why}")));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

/// Told boxes beyond the friction capacity (1.2–2.5 × of it) lifted at once: each slides out of
/// the grip, and `slip` is raised within 50 ms of the true slip passing 1 mm (measured 18–31 ms):
/// the pads take the told weight's 2 μ f_max share at once and can take no more at f_max
/// (`SlipGuard::observe_lift`, "held short at the limit"). On main d36d5d2 the same cells were
/// named 147–234 ms after the 1 mm, when the box had all but fallen out.
#[test]
fn told_boxes_beyond_capacity_lifted_at_once_are_named_within_50_ms() {
    let r = sweep_grid(&Grid {
        masses: vec![4.0, 5.6],
        mus: vec![0.1, 0.2],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    });
    assert_eq!(r.cells.len(), 4);
    let mut bad = Vec::new();
    for c in &r.cells {
        assert!(!c.holdable, "{}", c.name);
        let named = c.slip_named_after_ms;
        if c.max_slip_mm <= 5.0
            || !c.warnings.iter().any(|w| w == "slip")
            || !named.is_some_and(|t| t <= 50.0)
        {
            bad.push(format!(
                "{}: {:?}, slip {:.1} mm, named {named:?} ms after 1 mm, {:?} {:?}",
                c.name, c.outcome, c.max_slip_mm, c.warnings, c.faults
            ));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}
