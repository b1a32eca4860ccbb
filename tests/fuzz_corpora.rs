//! Replays every committed fuzz corpus file (`fuzz/corpus/<target>/`) through the same
//! entry points the cargo-fuzz targets call (`fuzz/harness.rs`), so the inputs that
//! once crashed, hung or exhausted memory stay regressions in an ordinary
//! `cargo test`.

#[allow(dead_code)]
#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::Path;

fn replay(target: &str, entry: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no corpus in {}", dir.display());
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let name = f.display().to_string();
        // A panic names the file that caused it.
        let result = std::panic::catch_unwind(|| entry(&bytes));
        assert!(result.is_ok(), "{name} made `{target}` panic");
    }
}

#[test]
fn force_csv_corpus_replays_cleanly() {
    replay("force_csv", harness::force_csv);
}

#[test]
fn episode_load_corpus_replays_cleanly() {
    replay("episode_load", harness::episode_load);
}

#[test]
fn checkpoint_load_corpus_replays_cleanly() {
    replay("checkpoint_load", harness::checkpoint_load);
}

#[test]
fn frame_decode_corpus_replays_cleanly() {
    replay("frame_decode", harness::frame_decode);
}

/// Writes the seed inputs of the four targets into `$NTI_FUZZ_SEEDS/<target>/`
/// (run by `scripts/make_fuzz_seeds.sh`; the fuzzer grows and minimises them into
/// `fuzz/corpus/`).
#[test]
#[ignore = "generator of the fuzz seeds, run by scripts/make_fuzz_seeds.sh"]
fn write_fuzz_seeds() {
    use image::{ImageFormat, RgbImage};
    use std::fs;
    let Ok(out) = std::env::var("NTI_FUZZ_SEEDS") else {
        return;
    };
    let out = Path::new(&out);
    let sep: &[u8] = &[0xFF, 0x00];
    let target = |t: &str| {
        let d = out.join(t);
        fs::create_dir_all(&d).unwrap();
        d
    };

    let d = target("force_csv");
    fs::write(
        d.join("plain.csv"),
        "t,Fx,Fy,Fz,F1,F2\n0,0,0,0,0,0\n0.1,1.6,-0.2,0.3,2.5,0.1\n0.2,0.4,0,0,0,6\n",
    )
    .unwrap();
    fs::write(
        d.join("extra_column.csv"),
        "t,F2,F1,Fz,Fy,Fx,tip\n0,1,2,3,4,5,6\n1,1e3,-2,3,4,5.5,6\n",
    )
    .unwrap();
    fs::write(
        d.join("huge.csv"),
        "t,Fx,Fy,Fz,F1,F2\n0,1e308,0,0,0,0\n1,1e308,0,0,0,0\n",
    )
    .unwrap();

    let png = |w, h| {
        let img = RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 40) as u8, (y * 60) as u8, 7]));
        let mut bytes = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut bytes), ImageFormat::Png)
            .unwrap();
        bytes
    };
    let d = target("frame_decode");
    fs::write(d.join("rgb.png"), png(6, 5)).unwrap();
    let gray = image::GrayImage::from_fn(5, 4, |x, _| image::Luma([(x * 60) as u8]));
    let mut bytes = Vec::new();
    gray.write_to(&mut std::io::Cursor::new(&mut bytes), ImageFormat::Png)
        .unwrap();
    fs::write(d.join("gray.png"), bytes).unwrap();
    let mut bytes = Vec::new();
    image::DynamicImage::ImageRgb8(RgbImage::from_pixel(8, 8, image::Rgb([200, 30, 30])))
        .write_to(&mut std::io::Cursor::new(&mut bytes), ImageFormat::Jpeg)
        .unwrap();
    fs::write(d.join("red.jpg"), bytes).unwrap();

    // A real two-step episode of 4x3 frames, written by the writer.
    let d = target("episode_load");
    let tmp = tempfile::tempdir().unwrap();
    let mut w =
        nti_data::DatasetWriter::create(tmp.path(), nti_data::DatasetInfo::new(10.0, 4, 3, "fuzz"))
            .unwrap();
    let mut e = w.begin_episode(nti_data::EpisodeSource::default()).unwrap();
    for k in 0..2 {
        let v = nti_data::StepValues {
            time_s: 0.1 * k as f64,
            prosthesis: nti_core::ProsthesisSample::new([0.5 * k as f64, 0.0, 0.0, 2.0, 0.0]),
            ..Default::default()
        };
        e.push(v, &RgbImage::new(4, 3)).unwrap();
    }
    e.finish(nti_data::Outcome::Success).unwrap();
    let ep = tmp.path().join("episodes/episode_000000");
    let mut seed = fs::read(ep.join("meta.json")).unwrap();
    seed.extend_from_slice(sep);
    seed.extend(fs::read(ep.join("data.safetensors")).unwrap());
    seed.extend_from_slice(sep);
    seed.extend(fs::read(ep.join("cam1/frame_000000.png")).unwrap());
    fs::write(d.join("two_steps"), seed).unwrap();

    // A tiny RACCT checkpoint (1x8x8 mask, d_model 8).
    let d = target("checkpoint_load");
    let cfg = nti_policy::PolicyConfig {
        image_height: 8,
        image_width: 8,
        chunk_size: 3,
        backbone: nti_policy::BackboneConfig::SmallCnn { channels: vec![4] },
        dim_model: 8,
        n_heads: 2,
        dim_feedforward: 8,
        n_encoder_layers: 1,
        n_vae_encoder_layers: 1,
        latent_dim: 2,
        recurrent_window: 2,
        ..nti_policy::PolicyConfig::small(nti_policy::Variant::Racct)
    };
    let varmap = candle_nn::VarMap::new();
    let model =
        nti_policy::ChunkingModel::new(&cfg, &varmap, 1, &candle_core::Device::Cpu).unwrap();
    let stats = nti_policy::NormStats::identity(1, cfg.state_dim, cfg.action_dim);
    let policy = nti_policy::ChunkingPolicy::new(model, varmap, stats).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    policy.save(tmp.path()).unwrap();
    let mut seed = fs::read(tmp.path().join("config.json")).unwrap();
    seed.extend_from_slice(sep);
    seed.extend(fs::read(tmp.path().join("stats.json")).unwrap());
    seed.extend_from_slice(sep);
    seed.extend(fs::read(tmp.path().join("model.safetensors")).unwrap());
    fs::write(d.join("tiny_racct"), seed).unwrap();
}
