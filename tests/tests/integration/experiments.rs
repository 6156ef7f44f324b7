//! The experiment runner: the same run in one process and over processes gives bit-identical
//! per-episode CSVs; the schedule changes the object set exactly at its episodes; every preset
//! runs end to end on a tiny budget and writes its CSVs, summary and plots.

use std::collections::BTreeMap;

use paprl_lab::distributed::Placement;
use paprl_lab::experiment::{
    CSV_HEADER, Options, RunInputs, STAGE, csv_rows, final_slots, run_in_process, run_path, run_preset,
};
use paprl_lab::preset::{BUILTIN, Change, ExpMethod, Preset};

const EXE: &str = env!("CARGO_BIN_EXE_paprl-under-test");

fn two_object_preset() -> Preset {
    let mut p = Preset::builtin("transfer").unwrap();
    p.name = "equality".into();
    p.episodes = 90;
    p.seeds = 1;
    p.methods = vec![ExpMethod::PapOnline];
    p.oracle_budget = 0;
    p.publish_every = 20;
    p.schedule =
        vec![Change { after: 30, join: vec![1], leave: vec![] }, Change { after: 60, join: vec![], leave: vec![0] }];
    p.learn.candidates = 500;
    p.learn.epsilon_decay_episodes = 30;
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_process_and_distributed_write_identical_csvs() {
    let preset = two_object_preset();
    let scene = paprl_env::scene::SceneSpec::load(&preset.scene).unwrap();
    let pretrained = BTreeMap::new();
    let inputs =
        RunInputs { preset: &preset, scene: &scene, method: ExpMethod::PapOnline, seed: 3, pretrained: &pretrained };
    let local = run_in_process(&inputs, |_| {}).await.unwrap();
    let distributed = async |placement: Placement| {
        let dir = tempfile::tempdir().unwrap();
        paprl_lab::distributed::run_distributed(&inputs, std::path::Path::new(EXE), dir.path(), placement, |_| {})
            .await
            .unwrap()
    };
    let remote = distributed(Placement::Scheduler).await;

    // The schedule, exactly: object 1 alone, then 1 and 2 from episode 30, then 2 from 60.
    let ids = |r: &paprl_proto::v1::EpisodeResult| r.objects.iter().map(|o| o.object_id).collect::<Vec<_>>();
    for (e, r) in local.iter().enumerate() {
        let want: Vec<u64> = match e {
            0..30 => vec![1],
            30..60 => vec![1, 2],
            _ => vec![2],
        };
        assert_eq!(ids(r), want, "episode {e}");
    }
    // The newcomer inherited what object 1 published, and acted on it.
    assert!(
        local[30..40].iter().flat_map(|r| &r.objects).any(|o| o.object_id == 2 && o.acted && o.model_in_use == "class"),
        "the newcomer never acted on its class's model"
    );
    let (a, b) =
        (csv_rows("equality", ExpMethod::PapOnline, 3, &local), csv_rows("equality", ExpMethod::PapOnline, 3, &remote));
    assert_eq!(local.len(), 90);
    assert!(a.lines().count() >= 90);
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "CSV row {i} differs between the transports");
    }
    assert_eq!(a, b);
    // Agents pinned to CPUs (`--pin-agents`) change where they run, not what they compute.
    let pinned = distributed(Placement::PinAgents).await;
    assert_eq!(a, csv_rows("equality", ExpMethod::PapOnline, 3, &pinned), "pinned agents changed the results");
}

/// `--pin-agents`' mechanism on a real service: every thread of a process started on one CPU
/// (its runtime's workers included, started after exec) may run on that CPU only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_service_started_on_a_cpu_keeps_every_thread_there() {
    let cpus = paprl_lab::launch::allowed_cpus().unwrap();
    let cpu = *cpus.last().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let args = ["registry".to_string(), "--store".into(), store];
    let mut reg = paprl_lab::launch::spawn_on(std::path::Path::new(EXE), dir.path(), "registry", &args, &[], Some(cpu))
        .await
        .unwrap();
    paprl_lab::launch::wait_healthy(&reg.addr, "paprl.v1.ClassRegistry", paprl_lab::launch::START_TIMEOUT)
        .await
        .unwrap();
    let pid = reg.child.id().unwrap();
    let mut threads = 0;
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let status = std::fs::read_to_string(t.unwrap().path().join("status")).unwrap();
        let allowed = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")).unwrap().trim().to_string();
        assert_eq!(allowed, cpu.to_string(), "a thread of the pinned registry may run elsewhere");
        threads += 1;
    }
    // A served registry runs more than its main thread: the check saw its runtime's workers.
    assert!(threads > 1, "only {threads} thread(s) seen");
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_preset_runs_end_to_end_on_a_tiny_budget() {
    let root = tempfile::tempdir().unwrap();
    for (name, _) in BUILTIN {
        let mut p = Preset::builtin(name).unwrap();
        p.episodes = 40;
        p.seeds = 2;
        p.last = 20;
        p.oracle_budget = 4;
        p.publish_every = 10;
        p.learn.candidates = 200;
        p.schedule = p.schedule.iter().map(|c| Change { after: c.after / 125, ..c.clone() }).collect();
        if let Some(src) = p.inherit_from.as_mut() {
            src.episodes = 40;
        }
        let staged = !p.schedule.is_empty() || p.inherit_from.is_some();
        let out = root.path().join(name);
        let slots = paprl_env::scene::SceneSpec::load(&p.scene).unwrap().slots.len();
        let options = || Options {
            out: out.clone(),
            cache: root.path().join("cache"),
            jobs: 2,
            force: false,
            distributed: None,
            placement: Placement::Scheduler,
            pretrain_episodes: 1500,
            tuning_episodes: 3,
            constant_grid: 1,
        };
        let opts = options();
        let p2 = p.clone();
        // The stages after the runs are announced, in order: one per seed, then the constant.
        let stages = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let seen = stages.clone();
        let on = move |label: &str, _: u64| {
            if let Some(s) = label.strip_prefix(STAGE) {
                seen.lock().unwrap().push(s.to_string());
            }
        };
        let report = tokio::task::spawn_blocking(move || run_preset(&p2, &opts, &on)).await.unwrap().unwrap();
        let stages = stages.lock().unwrap().clone();
        // The count first, so that a missing stage fails with the list rather than an index.
        assert_eq!(stages.len(), 3 + usize::from(staged), "{name}: {stages:?}");
        assert!(stages[0].starts_with("references on world seed 0 (1 of 2;"), "{name}: {stages:?}");
        assert!(stages[1].starts_with("references on world seed 1 (2 of 2;"), "{name}: {stages:?}");
        assert!(stages[2].starts_with("the best constant action"), "{name}: {stages:?}");
        assert_eq!(report.methods.len(), p.methods.len(), "{name}");
        for m in &report.methods {
            assert_eq!(m.final_mean_per_seed.len(), 2, "{name} {}", m.method);
            assert!(m.normalised.is_some(), "{name}: no normalised score despite an oracle");
            let csv = std::fs::read_to_string(run_path(&out, name, m.method, 0)).unwrap();
            assert!(csv.starts_with(CSV_HEADER));
            assert!(csv.lines().count() > 40, "{name}: {} rows", csv.lines().count());
        }
        let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
        assert!(summary.contains("\"final_mean\"") && summary.contains("\"commit\""), "{name}");
        let png = std::fs::metadata(out.join(format!("{name}.png"))).unwrap().len();
        assert!(png > 10_000, "{name}: PNG of {png} bytes");
        let svg = std::fs::read_to_string(out.join(format!("{name}.svg"))).unwrap();
        let paths = svg.matches("<polyline").count() + svg.matches("<polygon").count() + svg.matches("<path").count();
        assert!(paths >= 2 * p.methods.len(), "{name}: {paths} paths in the SVG");
        // Every reference line is labelled, the start-shifted oracle (how chaotic the outcome is
        // in the ball's state) among them.
        for label in [
            "oracle ",
            "random ",
            "robust oracle (±2 % action noise) ",
            "oracle, start ±1 mm, ±1 mm/s ",
            "best constant ",
        ] {
            // plotters writes each text on a line of its own, and the legend wraps long labels
            // over several: the text lines, joined, hold every label.
            let text = svg.lines().filter(|l| !l.trim_start().starts_with('<')).collect::<Vec<_>>().join(" ");
            assert!(text.contains(label.trim_end()), "{name}: no {label:?} in the SVG's text");
        }
        // A second invocation skips the finished runs and summarises them again.
        let opts = options();
        let again = tokio::task::spawn_blocking(move || run_preset(&p, &opts, &|_, _| {})).await.unwrap().unwrap();
        assert_eq!(again.runs_this_pass, 0, "{name}: finished runs were run again");
        assert_eq!((again.run_seconds, again.episodes_run), (report.run_seconds, report.episodes_run), "{name}");
        let c = report.constant.as_ref().expect("a constant reference next to the oracle");
        assert_eq!(c.per_seed.len(), 2, "{name}");
        assert_eq!(c.constant.actions.len(), final_slots(&report.preset, slots).len(), "{name}");
        assert_eq!(report.phases.len(), report.preset.schedule.len() + usize::from(staged), "{name}");
        // Every change is measured from where it comes, and each that brought objects in
        // after episode 0 has its plot aligned at the change.
        let starts = usize::from(report.preset.inherit_from.is_some());
        assert_eq!(report.changes.len(), report.preset.schedule.len() + starts, "{name}");
        for c in &report.changes {
            assert_eq!(c.methods.len(), report.preset.methods.len(), "{name}");
            assert!(c.methods.iter().all(|m| m.after.iter().all(|x| x.per_seed.len() == 2)), "{name}");
            if c.after > 0 && !c.joined.is_empty() {
                let svg = std::fs::read_to_string(out.join(format!("{name}-after-{}.svg", c.after))).unwrap();
                assert!(svg.contains(&format!("episodes since episode {}", c.after)), "{name}");
            }
        }
        if report.preset.inherit_from.is_some() {
            // The objects of pap-online start from what the source world published and those of
            // pap-fresh from nothing: on the same world seed their rows (all but the method's
            // name: rewards, which model is in use, trust factors) differ.
            let rows = |m| {
                let csv = std::fs::read_to_string(run_path(&out, name, m, 0)).unwrap();
                csv.lines().skip(1).map(|l| l.split(',').skip(2).collect::<Vec<_>>().join(",")).collect::<Vec<_>>()
            };
            assert_ne!(
                rows(ExpMethod::PapOnline),
                rows(ExpMethod::PapFresh),
                "{name}: the source world changed nothing"
            );
        }
        assert_eq!(again.methods[0].final_mean_per_seed, report.methods[0].final_mean_per_seed);
    }
}

/// `paprl experiment` with its output piped (a log, CI): no terminal, so no bar — plain progress
/// lines on stderr instead, the table on stdout, and the files written.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_piped_experiment_prints_plain_progress_lines_and_its_table() {
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = tokio::process::Command::new(EXE);
    cmd.args(["experiment", "fig3-single-rotating", "--episodes", "30", "--seeds", "2", "--methods", "dqn"])
        .args(["--oracle-budget", "0", "--candidates", "50", "--jobs", "2", "--out"])
        .arg(dir.path())
        .kill_on_drop(true);
    let out = tokio::time::timeout(std::time::Duration::from_secs(300), cmd.output())
        .await
        .expect("paprl experiment did not finish in 300 s")
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}{stderr}");
    let last =
        stderr.lines().rfind(|l| l.contains("episodes (")).unwrap_or_else(|| panic!("no progress line: {stderr}"));
    assert!(last.starts_with("fig3-single-rotating: 60/60 episodes (100 %), "), "{last}");
    assert!(last.contains(" episodes/s, ") && last.ends_with(" elapsed"), "{last}");
    assert!(!stderr.contains('\u{1b}'), "terminal escapes in piped output: {stderr:?}");
    assert!(stdout.contains("fig3-single-rotating — 30 episodes × 2 seeds") && stdout.contains("\ndqn "), "{stdout}");
    assert!(dir.path().join("summary.json").exists() && dir.path().join("fig3-single-rotating.png").exists());
}
