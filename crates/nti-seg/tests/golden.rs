//! Golden tests against scikit-image, SciPy and NumPy: the files in
//! `testdata/seg/` are written by `scripts/seg_goldens.py`.

use nti_seg::{
    distance_to_background, fit_quadratic, label_components, remove_small_components, skeletonize,
    BinaryMask, Connectivity,
};
use serde_json::Value;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../testdata/seg");

fn manifest() -> Value {
    let text = std::fs::read_to_string(format!("{ROOT}/goldens.json")).expect("goldens.json");
    serde_json::from_str(&text).expect("valid json")
}

fn names() -> Vec<String> {
    manifest()["masks"]
        .as_array()
        .expect("masks")
        .iter()
        .map(|m| m["name"].as_str().expect("name").to_owned())
        .collect()
}

fn load_mask(dir: &str, name: &str) -> BinaryMask {
    let img = image::open(format!("{ROOT}/{dir}/{name}.png"))
        .expect("png")
        .to_luma8();
    BinaryMask::from_gray(&img).expect("mask")
}

fn load_labels(dir: &str, name: &str) -> Vec<u32> {
    let img = image::open(format!("{ROOT}/{dir}/{name}.png"))
        .expect("png")
        .to_luma16();
    img.as_raw().iter().map(|&v| u32::from(v)).collect()
}

fn first_difference(a: &BinaryMask, b: &BinaryMask) -> Option<(u32, u32)> {
    let w = a.width();
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .position(|(x, y)| x != y)
        .map(|i| (i as u32 % w, i as u32 / w))
}

#[test]
fn golden_set_covers_the_shapes_the_issue_lists() {
    let names = names();
    for required in [
        "curved_tube_spurs",
        "diagonal_2px",
        "square_2x2",
        "border_objects",
        "ring",
        "t_junction",
        "x_junction",
        "bench_tube_640x480",
    ] {
        assert!(names.iter().any(|n| n == required), "missing {required}");
    }
}

#[test]
fn skeletonize_is_pixel_identical_to_scikit_image() {
    let mut checked = 0;
    for name in names() {
        let mask = load_mask("masks", &name);
        let expected = load_mask("skeleton", &name);
        let got = skeletonize(&mask);
        assert_eq!(
            first_difference(&got, &expected),
            None,
            "{name}: skeleton differs (got {} px, skimage {} px)",
            got.count(),
            expected.count()
        );
        checked += 1;
    }
    assert!(checked >= 20);
}

#[test]
fn four_connected_labels_equal_scipy_ndimage_label() {
    let m = manifest();
    for entry in m["masks"].as_array().expect("masks") {
        let name = entry["name"].as_str().expect("name");
        let labels = label_components(&load_mask("masks", name), Connectivity::Four);
        assert_eq!(
            labels.count() as u64,
            entry["labels4"].as_u64().expect("n"),
            "{name}"
        );
        assert_eq!(labels.as_raw(), &load_labels("label4", name)[..], "{name}");
    }
}

#[test]
fn eight_connected_labels_equal_scipy_ndimage_label_with_full_structure() {
    let m = manifest();
    for entry in m["masks"].as_array().expect("masks") {
        let name = entry["name"].as_str().expect("name");
        let labels = label_components(&load_mask("masks", name), Connectivity::Eight);
        assert_eq!(
            labels.count() as u64,
            entry["labels8"].as_u64().expect("n"),
            "{name}"
        );
        assert_eq!(labels.as_raw(), &load_labels("label8", name)[..], "{name}");
    }
}

#[test]
fn small_component_removal_equals_remove_small_objects_max_size() {
    let m = manifest();
    for t in m["removal_thresholds"].as_array().expect("thresholds") {
        let t = t.as_u64().expect("t") as usize;
        for name in names() {
            let mask = load_mask("masks", &name);
            let got = remove_small_components(&mask, t, Connectivity::Four);
            let expected = load_mask("removed", &format!("{name}_{t}"));
            assert_eq!(
                first_difference(&got, &expected),
                None,
                "{name} max_area {t}"
            );
        }
    }
}

#[test]
fn distance_to_background_equals_scipy_distance_transform_edt_on_skeletons() {
    let m = manifest();
    let mut checked = 0;
    for entry in m["masks"].as_array().expect("masks") {
        let Some(points) = entry.get("edt_on_skeleton") else {
            continue;
        };
        let mask = load_mask("masks", entry["name"].as_str().expect("name"));
        for p in points.as_array().expect("points") {
            let x = p[0].as_u64().expect("x") as u32;
            let y = p[1].as_u64().expect("y") as u32;
            let d = p[2].as_f64().expect("d");
            let got = distance_to_background(&mask, x, y).expect("has background");
            assert!((got - d).abs() < 1e-12, "({x},{y}): {got} vs {d}");
            checked += 1;
        }
    }
    assert!(checked > 500);
}

#[test]
fn quadratic_fit_equals_numpy_polyfit_to_1e_minus_9_relative() {
    let m = manifest();
    for case in m["polyfit"].as_array().expect("polyfit") {
        let vec = |k: &str| -> Vec<f64> {
            case[k]
                .as_array()
                .expect(k)
                .iter()
                .map(|v| v.as_f64().expect("f64"))
                .collect()
        };
        let (t, v, expected) = (vec("x"), vec("y"), vec("coefficients"));
        let got = fit_quadratic(&t, &v).expect("fit");
        for (g, e) in got.iter().zip(&expected) {
            let rel = (g - e).abs() / e.abs();
            assert!(rel < 1e-9, "{}: {g} vs {e} (rel {rel:e})", case["name"]);
        }
    }
}

fn unpack(hex: &str, width: u32, height: u32) -> BinaryMask {
    let bytes: Vec<u8> = (0..hex.len() / 2)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("hex"))
        .collect();
    BinaryMask::from_fn(width, height, |x, y| {
        let i = (y * width + x) as usize;
        bytes[i / 8] >> (7 - i % 8) & 1 != 0
    })
    .expect("mask")
}

#[test]
fn skeletonize_is_pixel_identical_to_scikit_image_on_random_masks() {
    let text = std::fs::read_to_string(format!("{ROOT}/skeleton_random.json"))
        .expect("skeleton_random.json");
    let doc: Value = serde_json::from_str(&text).expect("valid json");
    let cases = doc["cases"].as_array().expect("cases");
    assert!(cases.len() >= 100);
    for (i, case) in cases.iter().enumerate() {
        let w = case["width"].as_u64().expect("width") as u32;
        let h = case["height"].as_u64().expect("height") as u32;
        let mask = unpack(case["mask"].as_str().expect("mask"), w, h);
        let expected = unpack(case["skeleton"].as_str().expect("skeleton"), w, h);
        let got = skeletonize(&mask);
        assert_eq!(
            first_difference(&got, &expected),
            None,
            "random mask {i} ({w}x{h}): skeleton differs from scikit-image"
        );
    }
}
