//! Speed of the phantom: one 10 s episode (100 control steps, 1000 physics
//! sub-steps) with Camera 1 rendered at 10 Hz. Simulated seconds per wall
//! second = 10 s / the reported time.

use criterion::{criterion_group, criterion_main, Criterion};
use nti_sim::{
    Camera, CameraConfig, Controller, OperatorKind, Phantom, PhantomConfig, ScriptedOperator,
};
use std::hint::black_box;

fn ten_second_episode(c: &mut Criterion) {
    let mut g = c.benchmark_group("phantom");
    g.sample_size(10);
    g.bench_function("10 s episode, render at 10 Hz", |b| {
        b.iter(|| {
            let mut p = Phantom::new(PhantomConfig::default(), 4).expect("phantom");
            let cam = Camera::new(CameraConfig::default(), 4);
            let mut op = ScriptedOperator::new(OperatorKind::Experienced, 4);
            for _ in 0..100 {
                black_box(cam.render(&p));
                let inc = op.act(&p);
                if p.step(inc).is_err() {
                    break;
                }
            }
            black_box(p.time_s())
        })
    });
    g.bench_function("one frame", |b| {
        let p = Phantom::new(PhantomConfig::default(), 4).expect("phantom");
        let cam = Camera::new(CameraConfig::default(), 4);
        b.iter(|| black_box(cam.render(&p)))
    });
    g.finish();
}

criterion_group!(benches, ten_second_episode);
criterion_main!(benches);
