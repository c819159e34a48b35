//! `wgrl aggregate` and its statistics: hand-computed values, determinism, the `rliable`
//! package's estimates on the same scores, and the command on run directories.

use wgrl::stats::{
    bootstrap_ci, bootstrap_ci_pair, iqm, mean, optimality_gap, percentile, pooled, probability_of_improvement,
};

#[test]
fn interquartile_mean_cuts_a_quarter_from_each_end() {
    assert_eq!(iqm(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]), 4.5);
    // n = 5: ⌊5/4⌋ = 1 cut from each end: (2 + 3 + 5) / 3.
    assert!((iqm(&[5.0, 1.0, 100.0, 2.0, 3.0]) - 10.0 / 3.0).abs() < 1e-12);
    assert_eq!(iqm(&[3.0, 1.0, 2.0]), 2.0);
}

#[test]
fn optimality_gap_caps_scores_at_the_target() {
    assert!((optimality_gap(&[50.0, 150.0, 100.0], 100.0) - 50.0 / 3.0).abs() < 1e-12);
    assert_eq!(optimality_gap(&[120.0, 200.0], 100.0), 0.0);
}

#[test]
fn probability_of_improvement_of_identical_and_separated_samples() {
    let a = vec![vec![1.0, 2.0, 3.0], vec![10.0, 20.0]];
    assert_eq!(probability_of_improvement(&a, &a), 0.5);
    let better = vec![vec![4.0, 5.0, 6.0], vec![30.0, 40.0]];
    assert_eq!(probability_of_improvement(&better, &a), 1.0);
    assert_eq!(probability_of_improvement(&a, &better), 0.0);
    // One task: 2 of 4 pairs won, 1 tied (half): (2 + 0.5) / 4.
    assert_eq!(probability_of_improvement(&[vec![1.0, 3.0]], &[vec![1.0, 2.0]]), 0.625);
}

#[test]
fn percentiles_interpolate_as_numpy_does() {
    assert_eq!(percentile(&[4.0, 1.0, 3.0, 2.0], 25.0), 1.75);
    assert_eq!(percentile(&[4.0, 1.0, 3.0, 2.0], 100.0), 4.0);
    assert_eq!(percentile(&[7.0], 2.5), 7.0);
}

#[test]
fn bootstrap_intervals_contain_a_symmetric_samples_mean_and_repeat_exactly() {
    let tasks = vec![vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0], vec![11.0, 12.0, 13.0, 14.0, 15.0]];
    let (lo, hi) = bootstrap_ci(&tasks, |t| mean(&pooled(t)), 2000, 0, 0.95);
    let m = mean(&pooled(&tasks));
    assert!(lo < m && m < hi && hi - lo > 1.0, "[{lo}, {hi}] around {m}");
    assert_eq!((lo, hi), bootstrap_ci(&tasks, |t| mean(&pooled(t)), 2000, 0, 0.95));
    assert_ne!((lo, hi), bootstrap_ci(&tasks, |t| mean(&pooled(t)), 2000, 1, 0.95));
    // A stratified resample keeps each task's run count: one run per task has no spread.
    let single = vec![vec![3.0], vec![5.0]];
    assert_eq!(bootstrap_ci(&single, |t| mean(&pooled(t)), 500, 0, 0.95), (4.0, 4.0));
    let (lo, hi) = bootstrap_ci_pair(&tasks, &tasks, probability_of_improvement, 1000, 0, 0.95);
    assert!(lo < 0.5 && 0.5 < hi, "[{lo}, {hi}]");
}

/// The same scores through rliable (the rliable paper's own package): point estimates equal,
/// intervals within 3 points of the 0–100 scale (the two resample with different streams).
#[test]
fn estimates_agree_with_rliable() {
    if !wgrl_engine::testing::python_has("rliable", "the rliable cross-check (pip install rliable)") {
        return;
    }
    // Two algorithms, 4 tasks, 5 runs each, normalized scores in 0..100 from a fixed formula.
    let score =
        |a: usize, t: usize, r: usize| ((a * 37 + t * 11 + r * 7) % 50) as f64 + 25.0 * a as f64 + 5.0 * t as f64;
    let algo = |a: usize| -> Vec<Vec<f64>> { (0..4).map(|t| (0..5).map(|r| score(a, t, r)).collect()).collect() };
    let (x, y) = (algo(0), algo(1));
    let reps = 2000;
    let ours = [iqm(&pooled(&x)), optimality_gap(&pooled(&x), 100.0), probability_of_improvement(&y, &x)];
    let cis = [
        bootstrap_ci(&x, |t| iqm(&pooled(t)), reps, 0, 0.95),
        bootstrap_ci(&x, |t| optimality_gap(&pooled(t), 100.0), reps, 0, 0.95),
        bootstrap_ci_pair(&y, &x, probability_of_improvement, reps, 0, 0.95),
    ];
    let runs_by_tasks = |s: &[Vec<f64>]| {
        // rliable's layout: (runs, tasks), scores on a 0..1 scale.
        let rows: Vec<String> = (0..5)
            .map(|r| format!("[{}]", (0..4).map(|t| format!("{}", s[t][r] / 100.0)).collect::<Vec<_>>().join(",")))
            .collect();
        format!("np.array([{}])", rows.join(","))
    };
    let script = format!(
        "import numpy as np\n\
         from rliable import library as rly, metrics\n\
         np.random.seed(0)\n\
         x, y = {}, {}\n\
         agg = lambda s: np.array([metrics.aggregate_iqm(s), metrics.aggregate_optimality_gap(s, 1.0)])\n\
         pt, ci = rly.get_interval_estimates({{'x': x}}, agg, reps={reps})\n\
         p, pci = rly.get_interval_estimates({{'yx': (y, x)}}, metrics.probability_of_improvement, reps={reps})\n\
         print(pt['x'][0], pt['x'][1], p['yx'], ci['x'][0][0], ci['x'][1][0], ci['x'][0][1], ci['x'][1][1], float(pci['yx'][0][0]), float(pci['yx'][1][0]))\n",
        runs_by_tasks(&x),
        runs_by_tasks(&y)
    );
    let out = std::process::Command::new("python3").args(["-c", &script]).output().unwrap();
    assert!(out.status.success(), "rliable: {}", String::from_utf8_lossy(&out.stderr));
    let v: Vec<f64> = String::from_utf8_lossy(&out.stdout).split_whitespace().map(|s| s.parse().unwrap()).collect();
    let theirs_points = [100.0 * v[0], 100.0 * v[1], v[2]];
    for (a, b) in ours.iter().zip(theirs_points) {
        assert!((a - b).abs() < 1e-9 * a.abs().max(1.0), "point estimate {a} vs rliable {b}");
    }
    // IQM and optimality gap on the 0..100 scale (3 points), the probability on 0..1 (0.05: its
    // bootstrap distribution moves in steps of 0.01 here, and rliable's draws are its own).
    let theirs_cis = [(100.0 * v[3], 100.0 * v[4]), (100.0 * v[5], 100.0 * v[6]), (v[7], v[8])];
    for (i, ((lo, hi), (tlo, thi))) in cis.iter().zip(theirs_cis).enumerate() {
        let tol = if i == 2 { 0.05 } else { 3.0 };
        assert!(
            (lo - tlo).abs() < tol && (hi - thi).abs() < tol,
            "interval {i}: [{lo}, {hi}] vs rliable [{tlo}, {thi}]"
        );
    }
}

/// Real (tiny) runs: BC and TD3+BC on a standard drawer dataset, two seeds each, aggregated.
#[test]
fn aggregate_reads_run_directories_into_scores_and_a_report() {
    let root = std::env::temp_dir().join(format!("wgrl-aggregate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(root.join("runs")).unwrap();
    let run = |args: &[&str]| std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
    let ok = |args: &[&str]| {
        let o = run(args);
        assert!(o.status.success(), "wgrl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    let data = root.join("drawer-medium.mcap");
    ok(&["dataset", "make", "--env", "drawer", "--kind", "medium", "--out", &p(&data)]);
    let config = root.join("offline.toml");
    let toml = format!(
        "[train]\nenv_steps = 0\noffline_updates = 5\neval_every = 5\neval_episodes = 2\nlog_every = 5\ndataset = {:?}\n",
        p(&data)
    );
    std::fs::write(&config, toml).unwrap();
    for algo in ["bc", "td3bc"] {
        for seed in ["0", "1"] {
            let out = root.join("runs").join(format!("{algo}-{seed}"));
            ok(&[
                "train",
                "--env",
                "drawer",
                "--algo",
                algo,
                "--config",
                &p(&config),
                "--seed",
                seed,
                "--backend",
                "cpu",
            ]
            .into_iter()
            .chain(["--out", &p(&out)])
            .collect::<Vec<_>>());
        }
    }
    // An unfinished run (no summary.json) is not a score.
    std::fs::create_dir_all(root.join("runs/unfinished/checkpoint")).unwrap();
    ok(&["aggregate", &p(&root.join("runs")), "--out", &p(&root), "--reps", "200"]);
    let csv = std::fs::read_to_string(root.join("scores.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "env,learner,dataset,config,seed,env_steps,updates,return,success,normalized,wall_seconds,run"
    );
    assert_eq!(lines.len(), 5, "{csv}");
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!((row[0], row[1], row[2], row[4], row[6]), ("drawer", "bc", "medium", "0", "5"), "{csv}");
    // Normalized: drawer scores by success, the expert's 1.0 and random's 0.0.
    let (success, normalized): (f64, f64) = (row[8].parse().unwrap(), row[9].parse().unwrap());
    assert!((normalized - 100.0 * success).abs() < 1e-9, "{csv}");
    let md = std::fs::read_to_string(root.join("baselines.md")).unwrap();
    let cell = |learner: &str| {
        md.lines().any(|l| l.starts_with(&format!("| drawer | {learner} | medium | ")) && l.contains(" | 2 | "))
    };
    assert!(cell("bc") && cell("td3bc"), "{md}");
    assert!(md.contains("Probability of improvement") && md.contains("| bc | 1 | 2 |"), "{md}");
    // The plots: PNG files a decoder reads, one learning-curve chart per env and the aggregate.
    for name in ["curves-drawer.png", "aggregate.png"] {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(root.join(name)).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert!(info.width >= 500 && info.height >= 100, "{name}: {}x{}", info.width, info.height);
    }
    // The same runs and seed give the same report.
    let again = root.join("again");
    ok(&["aggregate", &p(&root.join("runs")), "--out", &p(&again), "--reps", "200"]);
    assert_eq!(md, std::fs::read_to_string(again.join("baselines.md")).unwrap());
    // A root without runs says so.
    let o = run(&["aggregate", &p(&root.join("runs/unfinished"))]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no finished run"));
}

#[test]
fn charts_draw_their_series_in_their_colours() {
    use wgrl::plot::{interval_chart, line_chart, ticks, Interval, Series};
    assert_eq!(ticks(0.0, 100.0, 5), vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
    assert_eq!(ticks(0.0, 20_000.0, 6), vec![0.0, 5000.0, 10_000.0, 15_000.0, 20_000.0]);
    let count = |c: &wgrl::plot::Canvas, rgb: [u8; 3]| {
        (0..c.height).flat_map(|y| (0..c.width).map(move |x| (x, y))).filter(|&(x, y)| c.pixel(x, y) == rgb).count()
    };
    let blue = [0, 114, 178];
    let orange = [230, 159, 0];
    let series = vec![
        Series { name: "bc medium".into(), points: vec![(0.0, 10.0, 5.0, 15.0), (1000.0, 60.0, 50.0, 70.0)] },
        Series { name: "iql mixed".into(), points: vec![(0.0, 0.0, 0.0, 0.0), (1000.0, 90.0, 80.0, 95.0)] },
    ];
    let c = line_chart("drawer", "updates", "score", (0.0, 100.0), &series);
    assert!(count(&c, blue) > 500 && count(&c, orange) > 500, "{} {}", count(&c, blue), count(&c, orange));
    // A series without points keeps its colour (the next one stays orange) and draws nothing.
    let emptied = vec![Series { name: "bc medium".into(), points: Vec::new() }, series.into_iter().nth(1).unwrap()];
    let c = line_chart("drawer", "updates", "score", (0.0, 100.0), &emptied);
    assert!(count(&c, blue) == 0 && count(&c, orange) > 500, "{} {}", count(&c, blue), count(&c, orange));
    let rows = vec![
        Interval { name: "bc".into(), value: 40.0, lo: 30.0, hi: 50.0 },
        Interval { name: "iql".into(), value: 70.0, lo: 65.0, hi: 90.0 },
    ];
    let c = interval_chart("iqm", "normalized score", &rows);
    // Each row's point marker is drawn in its colour.
    let (first, second) = (count(&c, blue), count(&c, orange));
    assert!(first > 50 && second > 50, "{first} {second}");
    let image = c.into_image();
    assert_eq!(image.rgba.len(), (image.width * image.height * 4) as usize);
}
