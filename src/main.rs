//! The `etclip` binary: parses the command line, runs the subcommand, renders
//! progress (indicatif) and maps errors to exit codes. The library never prints.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

use etclip::cli::{Cli, Command, EvalArgs};
use etclip::env::AlfredEnv;
use etclip::eval::{self, EpisodeResult, EvalSettings, InProcess, Reporter, Runner};
use etclip::metrics::Breakdown;
use etclip::report::{self, ResultsFile, Summary};
use etclip::sim::{PySim, SimConfig};
use etclip::{leaderboard, loader, merge, policy};

fn main() -> ExitCode {
    let cli = Cli::parse();
    pin_thread_count(&cli.command);
    keep_freed_memory();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            let usage = e.downcast_ref::<etclip::cli::UsageError>().is_some()
                || matches!(e.downcast_ref::<etclip::debug::DebugError>(), Some(etclip::debug::DebugError::Usage(_)));
            // 2 for a command line etclip cannot run (as clap's own errors), 1 for what went wrong running it.
            ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

/// Without `RAYON_NUM_THREADS`, candle works its default thread count out again for every CPU matrix
/// product (and our fused kernels for every op), reading /proc/cpuinfo each time: about 0.1 ms a read, 3 ms
/// of a closed-loop decision. Setting the variable once keeps the threads and drops the reads, here and in
/// the worker processes that inherit it. Closed-loop commands decide one frame at a time, products too
/// small to split: there idle threads only spin (CPU time a decision pays, and a core the other workers
/// lack), so they default to one thread a process and scale with `--workers`; the rest take all cores.
/// The stub's numpy arrays are as small, so OpenBLAS gets one thread too.
fn pin_thread_count(command: &Command) {
    use etclip::bench::BenchCommand;
    let closed_loop = matches!(
        command,
        Command::Eval(_) | Command::Worker | Command::Debug(_) | Command::Replay(_) | Command::Bench(BenchCommand::Eval(_) | BenchCommand::Workers(_))
    );
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = if closed_loop { 1 } else { candle_core::utils::get_num_threads() };
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    if std::env::var_os("OPENBLAS_NUM_THREADS").is_none() {
        std::env::set_var("OPENBLAS_NUM_THREADS", "1");
    }
}

/// glibc returns every freed block of 128 KiB or more to the kernel (mmap), so each training step's tensors
/// come back as fresh pages that the kernel faults in and zeroes: at E.T.'s width that was a fifth of a
/// step's CPU time. Serving all blocks from the heap and never trimming it keeps them for reuse; the peak
/// resident set stays what it was.
fn keep_freed_memory() {
    // SAFETY: mallopt only changes allocator settings; called before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// The error and its causes on one line, each cause once: error types that
/// print their source in their own message (`"{path}: {source}"`) also return
/// it from `source()`, so a cause the text already holds is not repeated.
fn message(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text = format!("{text}: {cause}");
        }
    }
    // `eprintln!` ends the line; a Python traceback's trailing break would leave a blank one.
    text.trim_end().to_string()
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Eval(args) => {
            let settings = args.settings().map_err(etclip::cli::UsageError)?;
            if args.show_settings {
                println!("{}", serde_json::to_string_pretty(&settings)?);
                return Ok(ExitCode::SUCCESS);
            }
            eval_cmd(&settings, &args)
        }
        Command::Failures(args) => {
            print!("{}", etclip::failures::command(&args)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Merge(args) => {
            let summary = merge::command(&args)?;
            print!("{}", summary.markdown());
            println!("wrote {}", args.out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::ExportLeaderboard(args) => {
            let (seen, unseen) = leaderboard::command(&args)?;
            println!("wrote {} (tests_seen {seen}, tests_unseen {unseen} episodes)", args.out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Gen(args) => {
            println!("{}", etclip::gen::command::command(&args, &mut ())?);
            Ok(ExitCode::SUCCESS)
        }
        Command::PretrainVision(args) => {
            etclip::train::command::pretrain_vision(&args).map(|_| ExitCode::SUCCESS)
        }
        Command::PretrainClip(args) => etclip::train::clip_command::pretrain_clip(&args).map(|_| ExitCode::SUCCESS),
        Command::Train(args) => etclip::train::command::train(&args).map(|_| ExitCode::SUCCESS),
        Command::Corrective(args) => etclip::train::corrective::command::corrective(&args).map(|_| ExitCode::SUCCESS),
        Command::Recipe(args) => etclip::recipe::run(&args).map(|_| ExitCode::SUCCESS),
        Command::Bench(cmd) => etclip::bench::bench(&cmd).map(|_| ExitCode::SUCCESS),
        Command::Report(args) => {
            for p in etclip::experiment::command::report_main(&args)? {
                println!("wrote {}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(args) => etclip::experiment::command::experiment_main(&args).map(|_| ExitCode::SUCCESS),
        Command::Subsets(args) => etclip::experiment::command::subsets_main(&args).map(|_| ExitCode::SUCCESS),
        Command::Objects(args) => etclip::experiment::command::objects_main(&args).map(|_| ExitCode::SUCCESS),
        Command::Debug(args) => etclip::debug::debug_main(&args)
            .map(|_| ExitCode::SUCCESS)
            .map_err(Into::into),
        Command::Replay(args) => {
            let (report, same) = etclip::debug::replay_main(&args)?;
            println!("{report}");
            Ok(if same {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::View(args) => {
            println!("wrote {}", etclip::debug::view_main(&args)?.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Worker => {
            eval::workers::serve(|cfg, env, settings| Ok(Box::new(etclip::skills::SkillRunner::new(env, etclip::skills::build(&cfg.policy)?, settings))))?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Progress bar with running SR and ETA.
struct Bar(ProgressBar);

impl Reporter for Bar {
    fn on_start(&mut self, n: usize) {
        self.0.set_length(n as u64);
    }
    fn on_result(&mut self, r: &EpisodeResult, so_far: &Breakdown) -> std::io::Result<()> {
        let a = &so_far.all;
        self.0
            .set_message(format!("SR {:.3} GC {:.3} | {}", a.sr, a.gc, r.id));
        self.0.inc(1);
        Ok(())
    }
}

fn eval_cmd(s: &EvalSettings, args: &EvalArgs) -> Result<ExitCode> {
    let start = Instant::now();
    let all = loader::list(&s.source_spec)
        .with_context(|| format!("listing episodes of {}", s.source))?;
    let prior = if s.resume {
        let torn = report::repair_results(&s.out)?;
        if torn > 0 {
            eprintln!("--resume: dropped a torn last line ({torn} bytes) of {}; its episode runs again", s.out.join(report::RESULTS).display());
        }
        report::read_results(&s.out)?
    } else {
        Vec::new()
    };
    let env = serde_json::to_value(&s.env)?;
    if let Some(r) = prior
        .iter()
        .find(|r| {
            let skills = r.skills.as_ref().map(|k| k.settings);
            r.env != env || !s.policy.ran_as(&r.policy) || r.subgoal_trials.is_some() != s.subgoals.is_some() || skills != s.skills
        })
    {
        bail!(
            "--resume: {} ran {} with settings {} (this run: {} with {env})",
            r.id,
            r.policy,
            r.env,
            s.policy.name()
        );
    }
    let done: std::collections::HashSet<&str> = prior.iter().map(|r| r.id.as_str()).collect();
    let selected = s.select(all);
    if selected.is_empty() {
        bail!("no episodes in {}", s.source);
    }
    let planned: Vec<String> = selected.iter().map(|r| r.id.clone()).collect();
    let refs: Vec<_> = selected
        .into_iter()
        .filter(|r| !done.contains(r.id.as_str()))
        .collect();
    let mut runner: Box<dyn Runner> = if let (Some(settings), 0) = (s.skills, s.workers) {
        let agent = etclip::skills::build(&s.policy)?;
        let sim = PySim::start(&SimConfig::new(s.backend).with_alfred_root(s.source_spec.alfred_root())).context("starting the simulator")?;
        let mut runner = etclip::skills::SkillRunner::new(AlfredEnv::new(sim, s.env.clone()), agent, settings);
        runner.trace = s.trace.clone().map(|dir| (dir, s.backend.name().to_string()));
        Box::new(runner)
    } else if let Some(dir) = &s.trace {
        let policy = policy::build(&s.policy)?;
        let sim = PySim::start(&SimConfig::new(s.backend).with_alfred_root(s.source_spec.alfred_root())).context("starting the simulator")?;
        let env = AlfredEnv::new(sim, s.env.clone());
        Box::new(etclip::debug::TracedRunner {
            env,
            policy,
            dir: dir.clone(),
            backend: s.backend.name().into(),
        })
    } else if s.workers == 0 {
        let policy = policy::build(&s.policy)?;
        let sim = PySim::start(&SimConfig::new(s.backend).with_alfred_root(s.source_spec.alfred_root())).context("starting the simulator")?;
        let mut runner = InProcess::new(AlfredEnv::new(sim, s.env.clone()), policy);
        runner.subgoals = s.subgoals.clone();
        Box::new(runner)
    } else {
        Box::new(eval::workers::Pool::new(s)?)
    };
    // Nothing is written before the policy and the simulator have started: a failed start leaves no files.
    if !s.resume && s.out.join(report::RESULTS).exists() {
        std::fs::remove_file(s.out.join(report::RESULTS))?;
    }
    report::write_planned(&s.out, planned.iter().map(String::as_str))?;
    let bar = if args.quiet || args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(refs.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} ETA {eta} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.enable_steady_tick(Duration::from_millis(500));
    let mut reporter = (Bar(bar.clone()), ResultsFile::open(&s.out)?);
    let tally = eval::run_eval(&refs, runner.as_mut(), &mut reporter, &prior);
    drop(runner);
    // Cleared before an error too, so the message starts its own line.
    bar.finish_and_clear();
    let tally = tally?;
    let summary = Summary::new(
        &tally,
        start.elapsed().as_secs_f64(),
        serde_json::to_value(s)?,
    );
    report::write_summary(&s.out, &summary)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !args.quiet {
        print!("{}", summary.markdown());
        println!("wrote {}", s.out.display());
    }
    if args.fail_on_error && summary.errors > 0 {
        eprintln!("error: {} errored (--fail-on-error); every result is in {}", report::count(summary.errors, "episode"), s.out.display());
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::message;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct Prints {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn a_cause_is_printed_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(Prints { path: "/x".into(), source: io() });
        assert_eq!(message(&e), "/x: no such file");
        let e = anyhow::Error::new(io()).context("listing episodes of /x");
        assert_eq!(message(&e), "listing episodes of /x: no such file");
        let e = anyhow::Error::new(Prints { path: "/x".into(), source: io() }).context("reading");
        assert_eq!(message(&e), "reading: /x: no such file");
    }
}
