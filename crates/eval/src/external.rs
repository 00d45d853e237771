//! External solvers: any program that reads a g2o file and writes one, registered in a TOML file
//! (`solvers.toml` at the repository root by default, or `--solvers-file`), run as a child process
//! with the harness's initialization, timeout and scoring.
//!
//! ```toml
//! [solvers."gtsam-lm:chordal"]
//! command = "adapters/gtsam/run.sh --init {init} {input} {output}"
//! init = "chordal"                    # none | chordal | odometry (default none)
//! setup = "adapters/gtsam/setup.sh"   # optional: makes the command runnable; run first
//! description = "GTSAM 4.3 LM from the harness's chordal initialization"
//! ```
//!
//! Placeholders: `{input}` (the graph, g2o or TORO as given), `{output}` (where the solver must write
//! its estimate as g2o: every vertex of the input, with its id), `{init}` (an initial estimate the
//! harness writes as g2o; requires `init` other than `none`), `{threads}`. Values are absolute paths,
//! shell-quoted; the command runs through `sh -c` in the registry file's folder, in its own process
//! group (a timeout kills the whole group). If its last stdout line is a JSON object, its `time_s`,
//! `iterations` and `stop` are reported as the solver's own.

use posegraph::{InitMethod, PoseGraph, ReadOptions};
use pudq::Pose2;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Which initial estimate the harness gives an external solver.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ExternalInit {
    /// None: the solver initializes itself (`{init}` is not available).
    #[default]
    None,
    /// The harness's chordal initialization.
    Chordal,
    /// Odometry composition along a spanning tree.
    Odometry,
}

/// One registry entry.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ExternalSolver {
    /// The command template.
    pub command: String,
    /// The initial estimate it receives.
    #[serde(default)]
    pub init: ExternalInit,
    /// A command that makes `command` runnable (idempotent; run before the first use).
    pub setup: Option<String>,
    /// A line for listings.
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistryFile {
    #[serde(default)]
    solvers: BTreeMap<String, ExternalSolver>,
}

/// A loaded registry: its entries and the folder its commands run in.
#[derive(Clone, Debug)]
pub struct Registry {
    /// The registry file.
    pub path: PathBuf,
    /// Its folder (the commands' working directory).
    pub dir: PathBuf,
    /// Entries by name.
    pub solvers: BTreeMap<String, ExternalSolver>,
}

const PLACEHOLDERS: [&str; 4] = ["{input}", "{output}", "{init}", "{threads}"];

/// The registry at `path`, or the default one: `solvers.toml` in the current folder, else at the
/// workspace root.
pub fn load(path: Option<&Path>) -> Result<Registry, String> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => {
            let here = PathBuf::from("solvers.toml");
            if here.is_file() {
                here
            } else {
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../../solvers.toml")
            }
        }
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        format!(
            "{}: {e} (the solver registry; pass --solvers-file)",
            path.display()
        )
    })?;
    let file: RegistryFile =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    for (name, s) in &file.solvers {
        validate(name, s).map_err(|e| format!("{}: solver \"{name}\": {e}", path.display()))?;
    }
    let path = path.canonicalize().unwrap_or(path);
    let dir = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    Ok(Registry {
        path,
        dir,
        solvers: file.solvers,
    })
}

fn validate(name: &str, s: &ExternalSolver) -> Result<(), String> {
    if name.is_empty() || name.contains(char::is_whitespace) {
        return Err("a name is non-empty, without spaces".into());
    }
    if s.command.trim().is_empty() {
        return Err("`command` is empty".into());
    }
    // Every {...} in the command must be a known placeholder.
    let mut rest = s.command.as_str();
    while let Some(i) = rest.find('{') {
        let end = rest[i..]
            .find('}')
            .ok_or_else(|| format!("unclosed `{{` in `{}`", s.command))?;
        let ph = &rest[i..i + end + 1];
        if !PLACEHOLDERS.contains(&ph) {
            return Err(format!(
                "unknown placeholder {ph} (known: {})",
                PLACEHOLDERS.join(", ")
            ));
        }
        rest = &rest[i + end + 1..];
    }
    if s.command.contains("{init}") && s.init == ExternalInit::None {
        return Err("the command uses {init} but `init` is none".into());
    }
    if !s.command.contains("{output}") {
        return Err("the command must write {output}".into());
    }
    Ok(())
}

impl Registry {
    /// The entry called `name`, or an error listing the registered ones.
    pub fn get(&self, name: &str) -> Result<&ExternalSolver, String> {
        self.solvers.get(name).ok_or_else(|| {
            format!(
                "{}: no solver \"{name}\" (registered: {})",
                self.path.display(),
                self.solvers.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })
    }
}

fn quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', r"'\''"))
}

/// What a finished external run gives back.
#[derive(Debug)]
pub struct ExternalRun {
    /// The estimate, in the input graph's vertex order.
    pub poses: Vec<Pose2>,
    /// Wall time of the whole process, seconds.
    pub wall_s: f64,
    /// Time the harness spent on the initial estimate, seconds.
    pub init_s: f64,
    /// The solver's own JSON summary (its last stdout line), if it printed one.
    pub reported: Option<serde_json::Value>,
}

/// Runs a shell command in `dir` in its own process group; kills the group after `limit` seconds.
/// Returns (exit status, stdout, stderr), or an error that names what happened.
fn run_shell(
    cmd: &str,
    dir: &Path,
    limit: Option<f64>,
) -> Result<(std::process::ExitStatus, String, String), String> {
    let mut c = Command::new("sh");
    c.arg("-c").arg(cmd).current_dir(dir);
    let Captured {
        mut child,
        out,
        err,
    } = Captured::spawn(&mut c).map_err(|e| format!("cannot start `sh -c {cmd}`: {e}"))?;
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if limit.is_some_and(|l| start.elapsed().as_secs_f64() > l) => {
                kill_group(&mut child);
                let _ = child.wait();
                return Err(format!(
                    "timeout after {} s (its process group was killed)",
                    limit.unwrap_or(0.0)
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(2)),
            Err(e) => return Err(format!("waiting for `{cmd}`: {e}")),
        }
    };
    Ok((
        status,
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    ))
}

/// A child leading its own process group (so [`kill_group`] reaches everything it started), its
/// stdin closed, and its stdout and stderr drained on their own threads so that a chatty child
/// cannot block on a full pipe.
pub(crate) struct Captured {
    pub child: std::process::Child,
    /// Everything the child writes to stdout, once it has closed it.
    pub out: std::thread::JoinHandle<String>,
    /// Everything the child writes to stderr, once it has closed it.
    pub err: std::thread::JoinHandle<String>,
}

impl Captured {
    /// Spawns `cmd` with piped stdout and stderr in a new process group, dying with this process
    /// ([`own_group_dying_with_parent`]).
    pub fn spawn(cmd: &mut Command) -> std::io::Result<Self> {
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        own_group_dying_with_parent(cmd);
        let mut child = cmd.spawn()?;
        fn drain<R: Read + Send + 'static>(r: Option<R>) -> std::thread::JoinHandle<String> {
            std::thread::spawn(move || {
                let mut s = Vec::new();
                if let Some(mut r) = r {
                    let _ = r.read_to_end(&mut s);
                }
                String::from_utf8_lossy(&s).into_owned()
            })
        }
        let out = drain(child.stdout.take());
        let err = drain(child.stderr.take());
        Ok(Self { child, out, err })
    }
}

/// Makes `cmd`'s child lead a process group of its own (so that [`kill_group`] at a timeout ends
/// everything it started) and, on Linux, get SIGKILL when the thread that spawns it dies. Without
/// the latter a child outlived its sweep: a Ctrl-C at the terminal reaches the sweep's process
/// group, not its children's, so `pgo scaling` stopped while its 10^6-pose solve went on for
/// minutes (and gigabytes) beside the next run. The death signal survives `exec`, so an external
/// solver that `sh -c` execs gets it too.
pub(crate) fn own_group_dying_with_parent(cmd: &mut Command) {
    #[cfg(unix)]
    std::os::unix::process::CommandExt::process_group(cmd, 0);
    #[cfg(target_os = "linux")]
    {
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec the closure makes two async-signal-safe system calls.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(cmd, move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent died before the call: nothing will send the signal now.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
    }
}

/// Kills a child's whole process group (the child leads it), or the child alone elsewhere.
pub fn kill_group(child: &mut std::process::Child) {
    #[cfg(unix)]
    {
        // SAFETY: killpg with the child's pid, which leads its own process group (process_group(0)).
        unsafe {
            libc::killpg(child.id() as libc::pid_t, libc::SIGKILL);
        }
    }
    let _ = child.kill();
}

/// Why a finished command failed, from its status and stderr.
fn failure(what: &str, status: std::process::ExitStatus, stderr: &str) -> String {
    let last = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim();
    #[cfg(unix)]
    if let Some(sig) = std::os::unix::process::ExitStatusExt::signal(&status) {
        return format!("{what} was killed by signal {sig}{}", tail(last));
    }
    match status.code() {
        Some(127) => format!("{what}: command not found{}", tail(last)),
        Some(c) => format!("{what} exited with status {c}{}", tail(last)),
        None => format!("{what} failed{}", tail(last)),
    }
}

fn tail(last: &str) -> String {
    if last.is_empty() {
        String::new()
    } else {
        format!(": {last}")
    }
}

/// Runs `entry`'s setup command, if it has one.
pub fn setup(registry: &Registry, name: &str, entry: &ExternalSolver) -> Result<(), String> {
    let Some(cmd) = &entry.setup else {
        return Ok(());
    };
    let (status, _, err) = run_shell(cmd, &registry.dir, None)?;
    if status.success() {
        Ok(())
    } else {
        Err(failure(
            &format!("setup of \"{name}\" (`{cmd}`)"),
            status,
            &err,
        ))
    }
}

/// Runs external solver `name` on `graph` (read from `input`): its setup (unless `skip_setup`),
/// the initial estimate, the command with the placeholders filled, and reads back its estimate.
pub fn run(
    registry: &Registry,
    name: &str,
    graph: &PoseGraph,
    input: &Path,
    threads: usize,
    time_limit: Option<f64>,
    skip_setup: bool,
) -> Result<ExternalRun, String> {
    let entry = registry.get(name)?;
    if !skip_setup {
        setup(registry, name, entry)?;
    }
    let work = std::env::temp_dir().join(format!(
        "pgo-external-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0)
    ));
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    let result = run_in(
        registry, name, entry, graph, input, threads, time_limit, &work,
    );
    let _ = std::fs::remove_dir_all(&work);
    result
}

#[allow(clippy::too_many_arguments)]
fn run_in(
    registry: &Registry,
    name: &str,
    entry: &ExternalSolver,
    graph: &PoseGraph,
    input: &Path,
    threads: usize,
    time_limit: Option<f64>,
    work: &Path,
) -> Result<ExternalRun, String> {
    let t = Instant::now();
    let init_path = work.join("init.g2o");
    let method = match entry.init {
        ExternalInit::None => None,
        ExternalInit::Chordal => Some(InitMethod::Chordal),
        ExternalInit::Odometry => Some(InitMethod::Odometry),
    };
    if let Some(m) = method {
        let poses = posegraph::initialize(graph, m, 0).map_err(|e| e.to_string())?;
        posegraph::write_g2o_with_poses(graph, &poses, &init_path).map_err(|e| e.to_string())?;
    }
    let init_s = t.elapsed().as_secs_f64();
    let output = work.join("output.g2o");
    let input = input.canonicalize().unwrap_or_else(|_| input.to_path_buf());
    let cmd = entry
        .command
        .replace("{input}", &quote(&input))
        .replace("{output}", &quote(&output))
        .replace("{init}", &quote(&init_path))
        .replace("{threads}", &threads.to_string());
    let t = Instant::now();
    let (status, stdout, stderr) = run_shell(&cmd, &registry.dir, time_limit)
        .map_err(|e| format!("external solver \"{name}\": {e}"))?;
    let wall_s = t.elapsed().as_secs_f64();
    if !status.success() {
        return Err(failure(
            &format!("external solver \"{name}\""),
            status,
            &stderr,
        ));
    }
    if !output.is_file() {
        return Err(format!(
            "external solver \"{name}\" exited 0 but wrote no estimate to {{output}}"
        ));
    }
    let est = posegraph::read_g2o(
        &output,
        &ReadOptions {
            skip_unknown: true,
            require_connected: false,
        },
    )
    .map_err(|e| format!("external solver \"{name}\" wrote an unreadable estimate: {e}"))?;
    let map = graph.match_vertices(&est).map_err(|e| {
        format!("external solver \"{name}\": its estimate does not cover the input: {e}")
    })?;
    let poses = map
        .iter()
        .map(|&k| {
            let v = &est.vertices[k];
            v.declared.then_some(v.pose).ok_or_else(|| {
                format!(
                    "external solver \"{name}\": its estimate has no VERTEX line for id {}",
                    v.id
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let reported = stdout
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.is_object());
    Ok(ExternalRun {
        poses,
        wall_s,
        init_s,
        reported,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RegistryFile, String> {
        let f: RegistryFile = toml::from_str(text).map_err(|e| e.to_string())?;
        for (n, s) in &f.solvers {
            validate(n, s)?;
        }
        Ok(f)
    }

    #[test]
    fn registry_entries_are_validated() {
        let ok = parse(
            "[solvers.\"a:b\"]\ncommand = \"x --init {init} {input} {output} -j {threads}\"\ninit = \"chordal\"\n",
        )
        .unwrap();
        assert_eq!(ok.solvers["a:b"].init, ExternalInit::Chordal);
        for (bad, why) in [
            (
                "[solvers.a]\ncommand = \"x {input} {output} {oops}\"\n",
                "unknown placeholder",
            ),
            ("[solvers.a]\ncommand = \"x {init} {output}\"\n", "init"),
            ("[solvers.a]\ncommand = \"x {input}\"\n", "{output}"),
            (
                "[solvers.a]\ncommand = \"x {output}\"\ninit = \"lago\"\n",
                "unknown variant",
            ),
            (
                "[solvers.a]\ncommand = \"x {output}\"\ncomand = 1\n",
                "unknown field",
            ),
        ] {
            let e = parse(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn quoting_survives_spaces_and_quotes() {
        assert_eq!(quote(Path::new("/a b/c'd")), r"'/a b/c'\''d'");
    }
}
