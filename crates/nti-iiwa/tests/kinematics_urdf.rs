//! nti's forward kinematics and Jacobian against lbr-stack's robot
//! descriptions (`lbr_description`), evaluated independently by
//! `scripts/iiwa_fk_goldens.py` on 300 joint configurations per model
//! (goldens in `testdata/iiwa/`). nti's base frame is lbr's `link_0` and
//! nti's flange lbr's `link_ee`: no fixed transform between them.

use nti_iiwa::{Lbr, TcpOffset};
use serde_json::Value;
use std::path::PathBuf;

fn load(model: &str) -> Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../../testdata/iiwa/fk_{model}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Largest (position m, rotation rad, Jacobian) errors over the goldens.
fn max_errors(lbr: Lbr, model: &str) -> (f64, f64, f64, usize) {
    let g = load(model);
    let lbr = lbr.with_tcp(TcpOffset::default());
    let (mut e_pos, mut e_rot, mut e_jac) = (0.0f64, 0.0f64, 0.0f64);
    let qs = g["q"].as_array().unwrap();
    for (k, q) in qs.iter().enumerate() {
        let q: [f64; 7] = floats(q).try_into().unwrap();
        let want = floats(&g["flange"][k]);
        let t = lbr.fk_flange(&q);
        let r = t.rotation.to_rotation_matrix();
        for i in 0..3 {
            e_pos = e_pos.max((t.translation.vector[i] - want[4 * i + 3]).abs());
            for j in 0..3 {
                // Matrix entries: a rotation error of δ rad moves an entry
                // by at most δ.
                e_rot = e_rot.max((r[(i, j)] - want[4 * i + j]).abs());
            }
        }
        let want = floats(&g["jacobian"][k]);
        let jac = lbr.jacobian(&q);
        for i in 0..6 {
            for j in 0..7 {
                e_jac = e_jac.max((jac[(i, j)] - want[7 * i + j]).abs());
            }
        }
    }
    (e_pos, e_rot, e_jac, qs.len())
}

#[test]
fn iiwa7_fk_and_jacobian_match_lbr_description() {
    let (p, r, j, n) = max_errors(Lbr::iiwa7(), "iiwa7");
    println!(
        "iiwa 7 R800, {n} configurations: position {p:.2e} m, rotation {r:.2e}, Jacobian {j:.2e}"
    );
    assert!(n >= 300);
    assert!(p < 1e-9 && r < 1e-9 && j < 1e-9, "{p:e} {r:e} {j:e}");
}

#[test]
fn iiwa14_fk_and_jacobian_match_lbr_description() {
    let (p, r, j, n) = max_errors(Lbr::iiwa14(), "iiwa14");
    println!(
        "iiwa 14 R820, {n} configurations: position {p:.2e} m, rotation {r:.2e}, Jacobian {j:.2e}"
    );
    assert!(n >= 300);
    assert!(p < 1e-9 && r < 1e-9 && j < 1e-9, "{p:e} {r:e} {j:e}");
}

#[test]
fn the_models_are_not_interchangeable() {
    // The check can fail: iiwa 7 kinematics against iiwa 14's description.
    let (p, _, _, _) = max_errors(Lbr::iiwa7(), "iiwa14");
    assert!(p > 1e-3, "{p}");
}
