//! Outside agents: a Python class (`py:`) and a remote process (`tcp:`, `unix:`) run closed loop through
//! `eval`, `--workers` and `debug` with the results of the same logic built in (`--policy scripted`);
//! what goes wrong with them (a raise, a malformed reply, an unknown class, a hang, a dropped connection)
//! errors the episode with the step and the reason, never the run. Embedded episodes, stub, loopback only.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::time::Duration;

use base64::Engine;
use serde_json::Value;

#[path = "support/cli.rs"]
mod cli;
#[path = "support/remote_server.rs"]
mod remote_server;
use cli::etclip;
use remote_server::Server;

const SCRIPTED: &str = "py:examples.agents.scripted:ScriptedAgent";
const EPISODES: &str = "6";


fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etclip-agents-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A result without what differs between equal runs (timing) and between equal agents (their name).
fn outcome(mut r: Value) -> Value {
    let o = r.as_object_mut().unwrap();
    o.remove("wall_s");
    o.remove("policy");
    r
}

/// `eval` on the first embedded episodes; the outcomes by episode id, and the policy name recorded.
fn eval(out: &Path, policy: &str, extra: &[&str]) -> (Vec<Value>, String) {
    let out_s = out.display().to_string();
    let mut args = vec!["eval", "--policy", policy, "--out", &out_s, "--overwrite", "-q"];
    if !extra.contains(&"--limit") {
        args.extend(["--limit", EPISODES]);
    }
    args.extend(extra);
    let run = etclip(&args, "");
    assert!(run.status.success(), "etclip {args:?}: {}", String::from_utf8_lossy(&run.stderr));
    let text = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
    let mut results: Vec<Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    results.sort_by(|a, b| a["id"].as_str().cmp(&b["id"].as_str()));
    let name = results[0]["policy"].as_str().unwrap().to_string();
    (results.into_iter().map(outcome).collect(), name)
}

#[test]
fn the_python_agent_gives_the_builtin_results_through_eval_workers_and_debug() {
    let dir = temp_dir("python");
    let (builtin, _) = eval(&dir.join("builtin"), "scripted", &[]);
    assert!(builtin.iter().all(|r| r["status"] == "ok"), "{builtin:?}");
    assert!(builtin.iter().any(|r| r["first_failure"].as_str().is_some_and(|f| f.contains("PickupObject"))));
    let (python, name) = eval(&dir.join("python"), SCRIPTED, &[]);
    assert_eq!(name, SCRIPTED);
    assert_eq!(python, builtin, "py: agent and its built-in twin disagree");
    let (workers, _) = eval(&dir.join("workers"), SCRIPTED, &["--workers", "2"]);
    assert_eq!(workers, builtin, "py: agent in two workers disagrees");
    let (args, name) = eval(&dir.join("args"), SCRIPTED, &["--policy-arg", "every=100", "--policy-arg", "max_steps=5"]);
    assert_eq!(name, format!("{SCRIPTED}(every=100,max_steps=5)"));
    assert!(args.iter().all(|r| r["decisions"] == 6 && r["end"] == "stop"), "--policy-arg not passed: {args:?}");

    // `debug` steps the same agent: its result line is eval's.
    let id = builtin[0]["id"].as_str().unwrap();
    let session = etclip(&["debug", "--policy", SCRIPTED, id], "step 2\nrun\nquit\n");
    let text = String::from_utf8_lossy(&session.stdout);
    assert!(session.status.success() && !text.contains("error:"), "{text}\n{}", String::from_utf8_lossy(&session.stderr));
    let line = text.lines().find_map(|l| l.strip_prefix("result ")).unwrap_or_else(|| panic!("no result line:\n{text}"));
    assert_eq!(outcome(serde_json::from_str(line).unwrap()), builtin[0], "debug and eval disagree");

    // `eval --trace` records the agent's point targets as masks, and the trace replays.
    let traces = dir.join("traces");
    let (traced, _) = eval(&dir.join("traced"), SCRIPTED, &["--trace", &traces.display().to_string(), "--limit", "1"]);
    let trace = traces.join(etclip::trace::folder_name(traced[0]["id"].as_str().unwrap()));
    let replay = etclip(&["replay", &trace.display().to_string()], "");
    assert!(String::from_utf8_lossy(&replay.stdout).contains("no difference"), "{replay:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_faulty_agent_errors_its_episode_with_the_step_and_the_problem() {
    let dir = temp_dir("faulty");
    let cases = [
        ("Raises", "step 2: policy: act: ValueError: the model fell over (faulty.py:"),
        ("Malformed", "step 0: policy: unknown action \"Fly\""),
        ("UnknownClass", "step 0: policy: PickupObject: unknown object class \"Unicorn\""),
        ("NotADict", "step 0: policy: act: TypeError: act() returned a int"),
    ];
    for (class, want) in cases {
        let (results, _) = eval(&dir.join(class), &format!("py:tests.agents.faulty:{class}"), &["--limit", "2"]);
        for r in &results {
            assert_eq!(r["status"], "error", "{class}: {r}");
            assert!(r["error"].as_str().unwrap().starts_with(want), "{class}: {}", r["error"]);
        }
    }
    let (blind, _) = eval(&dir.join("blind"), "py:tests.agents.faulty:Blind", &["--limit", "1"]);
    assert_eq!(blind[0]["status"], "ok", "{}", blind[0]);

    // Oracle mode only when asked on the command line, and then recorded in the policy name.
    let out = dir.join("oracle").display().to_string();
    let refused = etclip(&["eval", "--policy", "py:tests.agents.faulty:Oracle", "--out", &out, "-q"], "");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("asks for oracle mode") && err.contains("--oracle"), "{err}");
    let (oracle, name) = eval(&dir.join("oracle"), "py:tests.agents.faulty:Oracle", &["--oracle", "--limit", "1"]);
    assert_eq!(oracle[0]["status"], "ok", "{}", oracle[0]);
    assert_eq!(name, "py:tests.agents.faulty:Oracle+oracle");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_remote_example_on_loopback_gives_the_in_process_results() {
    let dir = temp_dir("remote");
    let (builtin, _) = eval(&dir.join("builtin"), "scripted", &[]);
    let tcp = Server::start(&["--tcp", "127.0.0.1:0"]);
    let (remote, name) = eval(&dir.join("tcp"), &tcp.address, &[]);
    assert_eq!(name, tcp.address);
    assert_eq!(remote, builtin, "over TCP");
    let (workers, _) = eval(&dir.join("tcp-workers"), &tcp.address, &["--workers", "2"]);
    assert_eq!(workers, builtin, "over TCP from two workers");
    let sock = dir.join("agent.sock").display().to_string();
    let unix = Server::start(&["--unix", &sock]);
    let (remote, _) = eval(&dir.join("unix"), &unix.address, &["--limit", "2"]);
    assert_eq!(remote, builtin[..2], "over a Unix socket");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A remote agent that answers hello and reset, then per connection: hangs on `act`, drops the
/// connection on `act`, or asks for PNG frames and stops once it got one.
fn flaky_agent() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = format!("tcp:{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for (k, stream) in listener.incoming().enumerate() {
            let mut stream = stream.unwrap();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut line = String::new();
                while reader.read_line(&mut line).unwrap_or(0) > 0 {
                    let msg: Value = serde_json::from_str(&line).unwrap();
                    line.clear();
                    let png = |m: &Value| {
                        let data = base64::engine::general_purpose::STANDARD.decode(m["obs"]["rgb"]["data"].as_str().unwrap()).unwrap();
                        m["obs"]["rgb"]["format"] == "png" && data.starts_with(b"\x89PNG")
                    };
                    let reply = match (msg["type"].as_str().unwrap(), k) {
                        ("hello", 2) => r#"{"type":"ready","frame_format":"png"}"#,
                        ("hello", _) => r#"{"type":"ready"}"#,
                        ("reset", _) => r#"{"type":"ok"}"#,
                        (_, 0) => {
                            std::thread::sleep(Duration::from_secs(30));
                            return;
                        }
                        (_, 1) => return,
                        _ if png(&msg) => r#"{"action":"<<stop>>"}"#,
                        _ => r#"{"error":"want a PNG frame"}"#,
                    };
                    writeln!(stream, "{reply}").unwrap();
                }
            });
        }
    });
    address
}

#[test]
fn a_hung_or_dropped_remote_agent_errors_its_episode_not_the_run() {
    let dir = temp_dir("flaky");
    let address = flaky_agent();
    let (results, _) = eval(&dir, &address, &["--limit", "3", "--decision-timeout", "1"]);
    let errors: Vec<&str> = results.iter().map(|r| r["error"].as_str().unwrap_or("")).collect();
    assert_eq!(errors.iter().filter(|e| e.starts_with("step 0: policy: ")).count(), 2, "{errors:?}");
    assert!(errors.iter().any(|e| e.ends_with("no answer within 1 s")), "{errors:?}");
    assert!(errors.iter().any(|e| e.ends_with("the agent closed the connection")), "{errors:?}");
    assert_eq!(results.iter().filter(|r| r["status"] == "ok").count(), 1, "{results:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
