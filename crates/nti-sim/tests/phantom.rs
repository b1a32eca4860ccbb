//! The phantom's specification (PHANTOM.md, "What it must show").

use nti_core::{Channel, PoseIncrement};
use nti_seg::{CoarseSegmenter, HsvSegmenter};
use nti_sim::{
    run_episode, Camera, CameraConfig, Controller, EpisodeOptions, OperatorKind, Phantom,
    PhantomConfig, Region, ScriptedOperator,
};

fn no_render() -> EpisodeOptions {
    EpisodeOptions {
        render: false,
        ..EpisodeOptions::default()
    }
}

/// A phantom driven by the experienced operator until `pred` holds.
fn drive_until(seed: u64, mut pred: impl FnMut(&Phantom) -> bool) -> Phantom {
    let mut p = Phantom::new(PhantomConfig::default(), seed).unwrap();
    let mut op = ScriptedOperator::new(OperatorKind::Experienced, seed);
    for _ in 0..250 {
        if pred(&p) {
            return p;
        }
        let inc = op.act(&p);
        p.step(inc).unwrap();
    }
    panic!("condition not reached in 25 s");
}

#[test]
fn free_tube_reads_zero_on_every_channel_to_noise() {
    let mut p = Phantom::new(PhantomConfig::default(), 3).unwrap();
    let noise = p.config().sensors.prosthesis_noise_n;
    for _ in 0..10 {
        p.step(PoseIncrement::ZERO).unwrap();
    }
    assert!(p.rod().contacts.is_empty(), "the tube starts in free space");
    for s in p.drain_samples() {
        for c in Channel::ALL {
            assert!(
                s.value[c].abs() < 6.0 * noise,
                "{c} reads {} N on a free tube",
                s.value[c]
            );
        }
    }
    let f = p.ee_force();
    let s = p.config().sensors;
    assert!(
        f.norm_n() < 6.0 * (s.ee_noise_n + s.ee_drift_n),
        "ee force {f:?} on a free tube"
    );
}

#[test]
fn gripper_force_balances_the_wall_forces_and_matches_virtual_work() {
    // Tube well inside, touching nostril, roof and the bend.
    let p = drive_until(2, |p| p.inserted_length_m() > 0.15);
    let mut rod = p.rod().clone();
    let air = p.airway().clone();
    let contact = p.params().contact;
    let solver = p.config().solver;
    rod.clear_friction_history();
    rod.solve(&air, &contact, &solver).unwrap();
    assert!(rod.contacts.len() >= 3);
    // The sum of the forces the tube puts on the walls.
    let on_walls = rod.contacts.iter().fold([0.0; 2], |s, c| {
        [s[0] - c.force_on_tube_n[0], s[1] - c.force_on_tube_n[1]]
    });
    let grip = rod.total_contact_force_n();
    let norm = (on_walls[0].hypot(on_walls[1])).max(1e-9);
    assert!(norm > 0.05, "a loaded tube ({norm} N)");
    for k in 0..2 {
        assert!((grip[k] + on_walls[k]).abs() < 0.01 * norm);
    }
    // Virtual work: the tube's force on the gripper is -dE*/dp_clamp.
    let h = 2e-6;
    for (k, g) in grip.iter().enumerate() {
        let energy_at = |d: f64| {
            let mut r = rod.clone();
            r.clamp[k] += d;
            r.clear_friction_history();
            r.solve(&air, &contact, &solver).unwrap();
            r.potential_energy_j(&air, &contact)
        };
        let de = (energy_at(h) - energy_at(-h)) / (2.0 * h);
        assert!(
            (-de - g).abs() < 0.01 * norm,
            "axis {k}: -dE/dp = {} N, gripper force {g} N",
            -de
        );
    }
}

#[test]
fn f2_reads_only_once_the_tip_is_at_the_bend_or_beyond() {
    let mut p = Phantom::new(PhantomConfig::default(), 5).unwrap();
    let mut op = ScriptedOperator::new(OperatorKind::Experienced, 5);
    let mut seen = 0.0_f64;
    for _ in 0..200 {
        let inc = op.act(&p);
        p.step(inc).unwrap();
        let st = p.privileged();
        if st.forces.f2_n > 0.0 {
            assert!(
                !matches!(st.region, Region::Outside | Region::Nasal),
                "F2 = {} N with the tip in {:?}",
                st.forces.f2_n,
                st.region
            );
        }
        seen = seen.max(st.forces.f2_n);
        if nti_sim::termination(&p).is_some() {
            break;
        }
    }
    assert!(
        seen > 0.3,
        "the tip does strike the posterior wall ({seen} N)"
    );
}

#[test]
fn same_seed_same_episode_bit_for_bit() {
    let opts = EpisodeOptions {
        render: true,
        ..EpisodeOptions::default()
    };
    let cfg = PhantomConfig::default();
    let run = || {
        let mut op = ScriptedOperator::new(OperatorKind::Novice, 11);
        let mut o = opts;
        o.render = false;
        run_episode(&cfg, 11, &mut op, &o).unwrap()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.samples.len(), b.samples.len());
    for (x, y) in a.samples.iter().zip(&b.samples) {
        assert_eq!(x.time_s.to_bits(), y.time_s.to_bits());
        for c in 0..5 {
            assert_eq!(x.value.forces_n[c].to_bits(), y.value.forces_n[c].to_bits());
        }
    }
    for (x, y) in a.steps.iter().zip(&b.steps) {
        assert_eq!(x.action, y.action);
        assert_eq!(x.ee_force, y.ee_force);
    }
    // Frames too.
    let p = drive_until(11, |p| p.inserted_length_m() > 0.05);
    let cam = Camera::new(CameraConfig::default(), 11);
    let (f1, m1) = cam.render(&p);
    let (f2, m2) = Camera::new(CameraConfig::default(), 11).render(&p);
    assert_eq!(f1.as_raw(), f2.as_raw());
    assert_eq!(m1.as_raw(), m2.as_raw());
    // A different seed is a different episode.
    let mut op = ScriptedOperator::new(OperatorKind::Novice, 12);
    let c = run_episode(&cfg, 12, &mut op, &no_render()).unwrap();
    assert_ne!(a.samples[50].value, c.samples[50].value);
}

fn success_rate(
    kind: OperatorKind,
    seeds: std::ops::Range<u64>,
) -> (f64, Vec<nti_sim::EpisodeRecord>) {
    let mut recs = Vec::new();
    for seed in seeds {
        let mut op = ScriptedOperator::new(kind, seed);
        recs.push(run_episode(&PhantomConfig::default(), seed, &mut op, &no_render()).unwrap());
    }
    let ok = recs.iter().filter(|r| r.outcome.success).count();
    (ok as f64 / recs.len() as f64, recs)
}

#[test]
fn experienced_operator_succeeds_in_paper_ranges_on_a_few_seeds() {
    let (rate, recs) = success_rate(OperatorKind::Experienced, 100..104);
    assert!(rate >= 0.75, "success rate {rate}");
    let times: Vec<f64> = recs
        .iter()
        .filter(|r| r.outcome.success)
        .map(|r| r.outcome.duration_s)
        .collect();
    let mean_time = times.iter().sum::<f64>() / times.len() as f64;
    assert!((8.0..=15.0).contains(&mean_time), "mean time {mean_time} s");
    for r in recs.iter().filter(|r| r.outcome.success) {
        let peak = Channel::ALL
            .iter()
            .map(|c| r.outcome.metrics.channel(*c).peak_n)
            .fold(0.0, f64::max);
        assert!((0.5..=8.0).contains(&peak), "peak {peak} N");
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    sum / n.max(1) as f64
}

/// The experienced operator's 50 seeded episodes, run once for the tests
/// that need them.
fn fifty_experienced() -> &'static (f64, Vec<nti_sim::EpisodeRecord>) {
    static RUNS: std::sync::OnceLock<(f64, Vec<nti_sim::EpisodeRecord>)> =
        std::sync::OnceLock::new();
    RUNS.get_or_init(|| success_rate(OperatorKind::Experienced, 1..51))
}

/// PHANTOM.md's statistics for the experienced operator over 50 seeded
/// episodes (no rendering): at least 90 % success, mean time 8–14 s, every
/// channel's mean peak in the paper's range of about 1–4 N with the nostril's
/// Fx the largest nostril channel, and at least half of the episodes kept by
/// the paper's 70 % training filter.
#[test]
fn fifty_experienced_episodes_land_in_the_paper_ranges() {
    let (rate, recs) = fifty_experienced();
    let rate = *rate;
    assert!(rate >= 0.9, "experienced success {rate}");
    let ok: Vec<_> = recs.iter().filter(|r| r.outcome.success).collect();
    let time = mean(ok.iter().map(|r| r.outcome.duration_s));
    assert!((8.0..=14.0).contains(&time), "mean time {time} s");
    let peak = |c: Channel| mean(ok.iter().map(|r| r.outcome.metrics.channel(c).peak_n));
    for c in Channel::ALL {
        assert!(
            (0.8..=4.0).contains(&peak(c)),
            "{c}: mean peak {} N",
            peak(c)
        );
    }
    assert!(
        peak(Channel::Fx) > peak(Channel::Fy) && peak(Channel::Fx) > peak(Channel::Fz),
        "Fx {} N is the largest nostril channel (Fy {}, Fz {})",
        peak(Channel::Fx),
        peak(Channel::Fy),
        peak(Channel::Fz)
    );
    let kept = ok
        .iter()
        .filter(|r| r.outcome.assessment.passes_filter)
        .count();
    assert!(kept * 2 >= recs.len(), "kept {kept} of {}", recs.len());
}

/// The novice over the same 50 seeds succeeds visibly less than the
/// experienced operator.
#[test]
fn fifty_episodes_novice_succeeds_visibly_less_than_experienced() {
    let (nov, _) = success_rate(OperatorKind::Novice, 1..51);
    let exp = fifty_experienced().0;
    assert!(nov < exp - 0.2, "novice {nov} vs experienced {exp}");
}

#[test]
fn classical_segmenter_reaches_iou_of_point_eight_on_rendered_frames() {
    let seg = HsvSegmenter::default();
    for seed in [1_u64, 7] {
        let p = drive_until(seed, |p| p.inserted_length_m() > 0.04);
        let cam = Camera::new(CameraConfig::default(), seed);
        let (frame, truth) = cam.render(&p);
        let mask = seg.segment(&frame).unwrap();
        let (mut inter, mut union) = (0usize, 0usize);
        for (x, y, t) in truth.enumerate_pixels() {
            let a = t.0[0] > 0;
            let b = mask.get(i64::from(x), i64::from(y));
            inter += usize::from(a && b);
            union += usize::from(a || b);
        }
        assert!(union > 500, "tube visible");
        let iou = inter as f64 / union as f64;
        assert!(iou >= 0.8, "seed {seed}: IoU {iou:.3}");
    }
}

#[test]
fn arbitrary_commands_give_finite_equilibria_or_a_solver_error() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut p = drive_until(9, |p| p.inserted_length_m() > 0.06);
    for _ in 0..40 {
        // Far beyond the limits, including NaN: the phantom clamps them.
        let inc = PoseIncrement::new(
            rng.random_range(-0.02..0.02),
            rng.random_range(-0.02..0.02),
            if rng.random_bool(0.1) {
                f64::NAN
            } else {
                rng.random_range(-0.2..0.2)
            },
        );
        match p.step(inc) {
            Ok(applied) => {
                assert!(applied.within(&p.config().control.limits));
                assert!(p
                    .rod()
                    .positions()
                    .iter()
                    .all(|q| q[0].is_finite() && q[1].is_finite()));
                assert!(p.last_prosthesis().value.first_non_finite().is_none());
            }
            Err(e) => {
                assert!(e.to_string().contains("converge"), "{e}");
                assert!(
                    p.step(PoseIncrement::ZERO).is_err(),
                    "a failed phantom stays halted"
                );
                return;
            }
        }
    }
}

#[test]
fn a_bad_configuration_is_refused_with_its_name() {
    let mut cfg = PhantomConfig::default();
    cfg.control.control_rate_hz = 0.0;
    let e = Phantom::new(cfg, 1).unwrap_err().to_string();
    assert!(e.contains("control.control_rate_hz"), "{e}");
    let mut cfg = PhantomConfig::default();
    cfg.tube.bending_stiffness_nm2 = f64::NAN;
    let e = Phantom::new(cfg, 1).unwrap_err().to_string();
    assert!(e.contains("bending_stiffness"), "{e}");
}

/// Where the tip passes 10 mm above the fork, as its offset from the pharynx
/// centreline (metres, positive posterior), for the experienced operator
/// with its force-driven wrist corrections (flex, centring) switched off and
/// the whole outside tube held turned about the nostril by `tilt_rad`.
fn tip_offset_above_the_fork(config: &PhantomConfig, seed: u64, tilt_rad: f64) -> f64 {
    let mut profile = OperatorKind::Experienced.profile();
    profile.entry_tilt_rad = tilt_rad;
    profile.centring_rad_per_n_s = 0.0;
    profile.flex_force_n = f64::INFINITY;
    let mut op = ScriptedOperator::with_profile(OperatorKind::Experienced, profile, seed);
    let mut p = Phantom::new(*config, seed).unwrap();
    let air = p.airway().config;
    for _ in 0..250 {
        let tip = p.rod().tip();
        if tip[1] <= air.fork_z_m + 0.010 {
            return tip[0] - air.pharynx_x_m();
        }
        let inc = op.act(&p);
        p.step(inc).unwrap();
    }
    panic!("seed {seed}: the tip did not reach the fork in 25 s");
}

/// The physics behind the phantom's one departure from PHANTOM.md's
/// narrative (the wrist cannot flex the tip away from the oesophagus): the
/// tube (EI 0.005 N·m², a 50° preform) must turn 90° through the
/// nasopharyngeal bend, is straighter than the bend and so rides the
/// posterior pharyngeal wall down to the fork whatever the wrist does.
/// Holding the tube turned by ±7° about the nostril, even with a nasal
/// passage opened to 14 mm half-width so that it cannot hold the tube's
/// direction, moves the tip above the fork by less than 1 mm.
#[test]
fn the_posterior_wall_not_the_wrist_sets_the_tip_path_at_the_fork() {
    let mut open = PhantomConfig::default();
    open.airway.nasal_half_width_m = 0.014;
    open.airway.nostril_half_width_m = 0.0046;
    for config in [PhantomConfig::default(), open] {
        for seed in [1, 4] {
            let down = tip_offset_above_the_fork(&config, seed, 0.12);
            let up = tip_offset_above_the_fork(&config, seed, -0.12);
            assert!(
                (down - up).abs() < 1e-3,
                "seed {seed}: tilt moved the tip by {:.2} mm",
                (down - up) * 1e3
            );
            assert!(
                down > 0.0 && up > 0.0,
                "the tip runs posterior: {down} {up}"
            );
        }
    }
}

/// "A tube tip that slides along the posterior wall goes into the
/// oesophagus": with an anatomy whose septum apex lies 1 mm anterior of the
/// pharynx centreline and an oesophageal inlet opened to 4.5 mm half-width,
/// the wall-riding tip of the experienced operator goes down the oesophagus
/// and the episode ends with that failure, not a success or a timeout.
#[test]
fn a_wall_riding_tip_goes_down_an_oesophagus_that_opens_behind_it() {
    let mut config = PhantomConfig::default();
    config.airway.septum_offset_m = -0.001;
    config.airway.oesophagus_half_width_m = 0.0045;
    for seed in [1, 2, 3] {
        let mut op = ScriptedOperator::new(OperatorKind::Experienced, seed);
        let rec = run_episode(&config, seed, &mut op, &no_render()).unwrap();
        assert_eq!(
            rec.outcome.failure,
            Some(nti_sim::FailureMode::Oesophagus),
            "seed {seed}: {:?}",
            rec.outcome
        );
        assert!(!rec.outcome.success);
    }
    // The same seeds on the default anatomy enter the trachea.
    for seed in [1, 2, 3] {
        let mut op = ScriptedOperator::new(OperatorKind::Experienced, seed);
        let rec = run_episode(&PhantomConfig::default(), seed, &mut op, &no_render()).unwrap();
        assert!(
            rec.outcome.success,
            "seed {seed}: {:?}",
            rec.outcome.failure
        );
    }
}

#[test]
fn a_steady_operator_does_not_depend_on_its_seed() {
    let config = PhantomConfig::default();
    let kind = OperatorKind::Experienced;
    let actions = |profile, operator_seed| {
        let mut op = ScriptedOperator::with_profile(kind, profile, operator_seed);
        let record = run_episode(&config, 7, &mut op, &no_render()).unwrap();
        record.steps.iter().map(|s| s.action).collect::<Vec<_>>()
    };
    // The same phantom (seed 7): the operator's own randomness is what differs.
    let (random_a, random_b) = (actions(kind.profile(), 1), actions(kind.profile(), 2));
    assert_ne!(
        random_a, random_b,
        "the seeded operator varies with its seed"
    );
    let steady = kind.profile().steady();
    let (steady_a, steady_b) = (actions(steady, 1), actions(steady, 2));
    assert!(steady_a.len() > 20, "the episode ran");
    assert_eq!(
        steady_a, steady_b,
        "without random terms the seed does not matter"
    );
}
