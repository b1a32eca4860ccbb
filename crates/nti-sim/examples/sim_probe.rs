use nti_sim::{run_episode, EpisodeOptions, OperatorKind, PhantomConfig, ScriptedOperator};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let op: OperatorKind = args
        .get(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(OperatorKind::Experienced);
    let n: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let render = args.get(3).is_some();
    let t0 = std::time::Instant::now();
    let mut succ = 0;
    for seed in 1..=n {
        let mut o = ScriptedOperator::new(op, seed);
        let rec = run_episode(
            &PhantomConfig::default(),
            seed,
            &mut o,
            &EpisodeOptions {
                render,
                ..Default::default()
            },
        )
        .unwrap();
        let m = &rec.outcome.metrics;
        let peaks: Vec<String> = m
            .channels
            .iter()
            .take(5)
            .map(|c| format!("{:.2}", c.metrics.peak_n))
            .collect();
        if rec.outcome.success {
            succ += 1;
        }
        println!(
            "seed {seed} ok={} {:?} t={:.1} peaks {:?} {:?}",
            rec.outcome.success,
            rec.outcome.failure,
            rec.outcome.duration_s,
            peaks,
            rec.outcome.message
        );
    }
    eprintln!("success {succ}/{n} wall {:?}", t0.elapsed());
}
