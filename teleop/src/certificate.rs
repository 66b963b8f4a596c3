//! Whether a scenario is certified, asked of `teleop-certify check --batch`, one
//! process for all the scenarios of a command, and remembered in a cache: the
//! certification links OpenBLAS, which `teleop` must not load (see the crate
//! documentation), so `sim`, `compare`, `sweep`, `merge` and `report` ask the
//! sibling binary, as `teleop certify` and `scripts/run.sh`'s pre-flight do.
//!
//! The effective scenario (every override and swept value applied) goes to the check
//! as its standalone TOML ([`Scenario::standalone_toml`]), so that what is certified
//! is exactly what is simulated and no file is written for it.
//!
//! **The cache.** A verdict is a function of that TOML text, of the `teleop-certify`
//! binary that computed it, and of the delay list a `delay = { model = "csv" }`
//! names (its validation reads it). Each verdict is kept in
//! `$XDG_CACHE_HOME/teleop/certify/` (`~/.cache/teleop/certify/` without it), one
//! small JSON file per verdict, named by the SHA-1 of that key and holding the key
//! itself: a file is used only when its key equals the asked one byte for byte, so
//! a hash collision, a truncated or a foreign file is a miss and is computed again.
//! The binary is named by its path, device, inode, size and modification time (its
//! baked commit alone would not tell two builds of one dirty tree apart); a rebuild
//! makes all of its verdicts misses. Files are written to a temporary name and
//! renamed, so a reader never sees half of one; without a cache directory that can
//! be created, or when a file cannot be written, the verdict is just not kept.
//! Nothing removes old files: each is a few kB, and deleting the directory is safe.

use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read};
use std::os::fd::{AsRawFd, OwnedFd};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::thread::JoinHandle;
use teleop_cli::CliError;
use teleop_common::config::Scenario;
use teleop_common::delay::DelayModel;

/// The check's answer for one scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Certification {
    /// `certified` of `teleop certify check --json`: the theorem of the scenario's
    /// protocol holds at its h and MAD and every sampled inner loop is stable.
    pub certified: bool,
    /// Why not, in the check's own words (its error message); empty when certified.
    pub why_not: String,
}

/// The `teleop-certify` binary beside the running `teleop`.
pub fn certify_binary() -> Result<PathBuf, CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Failed(format!("cannot locate the teleop binary: {e}")))?;
    Ok(exe.with_file_name("teleop-certify"))
}

/// Checks one scenario: the cache, else a `teleop-certify check --batch` process
/// started for it.
pub fn check(s: &Scenario) -> Result<Certification, CliError> {
    Checker::new()?.check(s)
}

/// Checks scenarios one after the other through the cache and at most one
/// `teleop-certify check --batch` process, started at the first scenario the cache
/// does not hold and ended when the checker is dropped: a command that certifies many
/// scenarios (`sweep`, `compare`) starts one process, or none.
pub struct Checker {
    binary: PathBuf,
    /// The binary's identity for the cache's key; `None`: it cannot be read (the
    /// binary is missing, which starting it will report), so nothing is cached.
    identity: Option<String>,
    cache: Option<Cache>,
    process: Option<Batch>,
}

impl Checker {
    /// A checker of the `teleop-certify` beside this binary, with the user's cache.
    pub fn new() -> Result<Checker, CliError> {
        let binary = certify_binary()?;
        Ok(Checker {
            identity: binary_identity(&binary),
            binary,
            cache: Cache::open(),
            process: None,
        })
    }

    /// The verdict on `s`: the cached one, or asked of the batch process and cached.
    pub fn check(&mut self, s: &Scenario) -> Result<Certification, CliError> {
        let toml = s.standalone_toml();
        let key = self
            .identity
            .as_ref()
            .and_then(|id| cache_key(id, &toml, s));
        if let (Some(cache), Some(key)) = (&self.cache, &key)
            && let Some(c) = cache.get(key)
        {
            return Ok(c);
        }
        let c = self.ask(&toml).map_err(|why| {
            CliError::Failed(format!("cannot certify scenario `{}`: {why}", s.name))
        })?;
        if let (Some(cache), Some(key)) = (&self.cache, &key) {
            cache.put(key, &c);
        }
        Ok(c)
    }

    /// Asks the batch process (started now if it is not running) about `toml`.
    /// After an error the process is ended: a next question starts another.
    fn ask(&mut self, toml: &str) -> Result<Certification, String> {
        let batch = match &mut self.process {
            Some(b) => b,
            None => self.process.insert(Batch::start(&self.binary)?),
        };
        let answer = batch.ask(toml);
        if answer.is_err()
            && let Some(b) = self.process.take()
        {
            b.stop();
        }
        answer
    }
}

impl Drop for Checker {
    fn drop(&mut self) {
        if let Some(b) = self.process.take() {
            b.finish();
        }
    }
}

/// One `teleop-certify check --batch` process: a request line in, an answer line out.
struct Batch {
    binary: PathBuf,
    child: Child,
    /// Our end of its stdin: a socket, not a pipe, so that a request to a process
    /// that has ended is an error ([`send_all`]), not a SIGPIPE that ends `teleop`
    /// without a word (`teleop_cli::main_with` restores SIGPIPE's default).
    stdin: Option<UnixStream>,
    stdout: BufReader<ChildStdout>,
    /// Reads the process's stderr (warnings, a panic's message) so that it never
    /// blocks on a full pipe; returns the last line, which names why it ended.
    stderr: Option<JoinHandle<String>>,
}

/// What `--batch` answers (see `teleop-certify check --batch`); its report is not
/// needed here.
#[derive(Debug, Deserialize)]
struct Answer {
    certified: Option<bool>,
    why_not: Option<String>,
    error: Option<String>,
}

impl Batch {
    fn start(binary: &Path) -> Result<Batch, String> {
        let (stdin, theirs) = UnixStream::pair()
            .map_err(|e| format!("cannot make a socket for {}: {e}", binary.display()))?;
        let mut child = Command::new(binary)
            .args(["check", "--batch"])
            .stdin(Stdio::from(OwnedFd::from(theirs)))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => format!(
                    "there is no {} (build it with `cargo build --release -p teleop-certify`)",
                    binary.display()
                ),
                _ => format!("cannot start {}: {e}", binary.display()),
            })?;
        let (Some(stdout), Some(stderr)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("{}: its pipes were not opened", binary.display()));
        };
        let stderr = std::thread::Builder::new()
            .name("certify-stderr".into())
            .spawn(move || last_line(stderr))
            .map_err(|e| format!("cannot start a thread to read its errors: {e}"))?;
        Ok(Batch {
            binary: binary.to_path_buf(),
            child,
            stdin: Some(stdin),
            stdout: BufReader::new(stdout),
            stderr: Some(stderr),
        })
    }

    /// One request, one answer.
    fn ask(&mut self, toml: &str) -> Result<Certification, String> {
        let what = || format!("{} check --batch", self.binary.display());
        let request = serde_json::json!({ "scenario": toml }).to_string() + "\n";
        let sent = match &self.stdin {
            Some(stdin) => send_all(stdin, request.as_bytes()),
            None => Err(std::io::ErrorKind::BrokenPipe.into()),
        };
        let mut line = String::new();
        let read = match sent {
            Ok(()) => self.stdout.read_line(&mut line),
            Err(e) => Err(e),
        };
        match read {
            Ok(n) if n > 0 => {}
            // Ended (or closed its pipes) before answering: why is on its stderr.
            _ => return Err(format!("{} {}", what(), self.ended())),
        }
        let answer: Answer = serde_json::from_str(&line).map_err(|e| {
            format!(
                "{}: its answer does not parse ({e}): {}",
                what(),
                line.trim()
            )
        })?;
        match answer {
            Answer { error: Some(e), .. } => Err(format!("{}: {e}", what())),
            Answer {
                certified: Some(certified),
                why_not,
                ..
            } => Ok(Certification {
                certified,
                why_not: match certified {
                    true => String::new(),
                    false => why_not.unwrap_or_default(),
                },
            }),
            Answer { .. } => Err(format!(
                "{}: its answer has neither `certified` nor `error`: {}",
                what(),
                line.trim()
            )),
        }
    }

    /// How the process ended, with the last line it printed on stderr; waits for it.
    fn ended(&mut self) -> String {
        self.stdin = None;
        let status = self.child.wait();
        let last = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let status = match status {
            Ok(s) => match s.code() {
                Some(c) => format!("exit {c}"),
                None => "killed by a signal".to_string(),
            },
            Err(e) => format!("cannot be waited for: {e}"),
        };
        match last.is_empty() {
            true => format!("ended before answering ({status})"),
            false => format!("ended before answering ({status}): {last}"),
        }
    }

    /// Closes its stdin, which ends it, and waits for it.
    fn finish(mut self) {
        self.stdin = None;
        let _ = self.child.wait();
        if let Some(h) = self.stderr.take() {
            let _ = h.join();
        }
    }

    /// Ends a process that failed.
    fn stop(mut self) {
        let _ = self.child.kill();
        self.finish();
    }
}

/// Writes all of `bytes` to `socket`; a peer that has gone is the error EPIPE, not
/// the signal SIGPIPE.
fn send_all(socket: &UnixStream, mut bytes: &[u8]) -> std::io::Result<()> {
    while !bytes.is_empty() {
        // SAFETY: the descriptor is `socket`'s, open while it is borrowed, and
        // `bytes` is a live slice of `bytes.len()` readable bytes.
        let n = unsafe {
            libc::send(
                socket.as_raw_fd(),
                bytes.as_ptr().cast(),
                bytes.len(),
                libc::MSG_NOSIGNAL,
            )
        };
        match usize::try_from(n) {
            Ok(n) => bytes = &bytes[n.min(bytes.len())..],
            Err(_) => {
                let e = std::io::Error::last_os_error();
                if e.kind() != std::io::ErrorKind::Interrupted {
                    return Err(e);
                }
            }
        }
    }
    Ok(())
}

/// Reads `r` to its end and returns its last non-empty line, trimmed.
fn last_line(r: impl Read) -> String {
    let mut last = String::new();
    for line in BufReader::new(r).lines() {
        match line {
            Ok(l) if !l.trim().is_empty() => last = l.trim().to_string(),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    last
}

/// The cache's name of the binary at `path` (see the module documentation).
fn binary_identity(path: &Path) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(path).ok()?;
    Some(format!(
        "{} dev {} inode {} size {} mtime {}.{:09}",
        path.display(),
        m.dev(),
        m.ino(),
        m.size(),
        m.mtime(),
        m.mtime_nsec()
    ))
}

/// The cache's key of `toml` (the standalone TOML of `s`) for the binary `identity`:
/// everything the verdict depends on, as text; `None` when a file the scenario
/// names cannot be read (then nothing is cached).
fn cache_key(identity: &str, toml: &str, s: &Scenario) -> Option<String> {
    let mut key = format!("teleop-certify {identity}\n");
    if let DelayModel::Csv { path } = &s.delay {
        let path = s.base_dir.join(path);
        let bytes = std::fs::read(&path).ok()?;
        key.push_str(&format!(
            "delay list {} sha1 {}\n",
            path.display(),
            sha1_smol::Sha1::from(&bytes).digest()
        ));
    }
    key.push_str(toml);
    Some(key)
}

/// A cached verdict: the key it answers, byte for byte, and the verdict.
#[derive(Debug, Serialize, Deserialize)]
struct Entry {
    key: String,
    #[serde(flatten)]
    certification: Certification,
}

/// The directory of cached verdicts (see the module documentation).
struct Cache {
    dir: PathBuf,
}

impl Cache {
    /// `$XDG_CACHE_HOME/teleop/certify` (an absolute `XDG_CACHE_HOME`, as the XDG
    /// base directory specification asks), else `$HOME/.cache/teleop/certify`,
    /// created; `None` when there is neither or it cannot be created.
    fn open() -> Option<Cache> {
        let env = |name: &str| std::env::var_os(name).map(PathBuf::from);
        let base = env("XDG_CACHE_HOME")
            .filter(|p| p.is_absolute())
            .or_else(|| {
                env("HOME")
                    .filter(|p| p.is_absolute())
                    .map(|h| h.join(".cache"))
            })?;
        Cache::at(base.join("teleop").join("certify"))
    }

    /// The cache in `dir`, created; `None` when it cannot be.
    fn at(dir: PathBuf) -> Option<Cache> {
        std::fs::create_dir_all(&dir).ok()?;
        Some(Cache { dir })
    }

    fn path(&self, key: &str) -> PathBuf {
        let name = sha1_smol::Sha1::from(key.as_bytes()).digest().to_string();
        self.dir.join(format!("{name}.json"))
    }

    /// The verdict cached for exactly `key`; `None` for a missing, unreadable,
    /// corrupt or foreign file.
    fn get(&self, key: &str) -> Option<Certification> {
        let text = std::fs::read_to_string(self.path(key)).ok()?;
        let entry: Entry = serde_json::from_str(&text).ok()?;
        (entry.key == key).then_some(entry.certification)
    }

    /// Keeps `c` for `key`: written to a temporary file beside it, then renamed over
    /// it. A failure is ignored: the verdict is computed again next time.
    fn put(&self, key: &str, c: &Certification) {
        let entry = Entry {
            key: key.to_string(),
            certification: c.clone(),
        };
        let Ok(text) = serde_json::to_string(&entry) else {
            return;
        };
        let path = self.path(key);
        let tmp = path.with_extension(format!("{}.{}.tmp", std::process::id(), unique()));
        if std::fs::write(&tmp, text).is_err() || std::fs::rename(&tmp, &path).is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
    }
}

/// A number no other call in this process returns: the temporary files of two
/// threads never share a name.
fn unique() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh directory under the system's temporary directory.
    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("teleop-cache-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_default();
        dir
    }

    fn verdict(certified: bool, why_not: &str) -> Certification {
        Certification {
            certified,
            why_not: why_not.into(),
        }
    }

    /// A kept verdict is found for its key and only for it; a corrupt or foreign file
    /// under its name is a miss that the next `put` replaces; no temporary file is
    /// left behind.
    #[test]
    fn the_cache_answers_only_its_exact_key_and_survives_corruption() {
        let dir = temp("entries");
        let cache = Cache::at(dir.join("c")).expect("a cache in a writable directory");
        let (key, other) = ("binary A\nname = \"x\"\n", "binary A\nname = \"y\"\n");
        assert_eq!(cache.get(key), None);
        cache.put(key, &verdict(false, "h too large"));
        assert_eq!(cache.get(key), Some(verdict(false, "h too large")));
        assert_eq!(cache.get(other), None);
        // Another key's entry under this key's name (a collision, a foreign file).
        let foreign = serde_json::json!({"key": other, "certified": true, "why_not": ""});
        std::fs::write(cache.path(key), foreign.to_string()).unwrap_or_default();
        assert_eq!(cache.get(key), None);
        for corrupt in ["", "{\"key\": ", "not json", "{\"key\": 3}"] {
            std::fs::write(cache.path(key), corrupt).unwrap_or_default();
            assert_eq!(cache.get(key), None, "{corrupt:?}");
        }
        cache.put(key, &verdict(true, ""));
        assert_eq!(cache.get(key), Some(verdict(true, "")));
        let names: Vec<String> = std::fs::read_dir(dir.join("c"))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert_eq!(names.len(), 1, "{names:?}");
        assert!(names[0].ends_with(".json"), "{names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Where no directory can be made (under a regular file) there is no cache, and
    /// a cache whose directory became unwritable keeps nothing and says nothing.
    #[test]
    fn an_unwritable_cache_is_no_cache() {
        let dir = temp("unwritable");
        let file = dir.join("file");
        std::fs::write(&file, "").unwrap_or_default();
        assert!(Cache::at(file.join("cache")).is_none());
        let gone = Cache {
            dir: file.join("cache"),
        };
        gone.put("k", &verdict(true, ""));
        assert_eq!(gone.get("k"), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The key changes with the binary's identity, with the TOML, and with the
    /// content of the delay list a CSV delay model reads; it cannot be made when
    /// that list is unreadable.
    #[test]
    fn the_key_covers_the_binary_the_scenario_and_its_delay_list() {
        let dir = temp("key");
        let list = dir.join("delays.csv");
        std::fs::write(&list, "T_k\n0.05\n").unwrap_or_default();
        let mut s = Scenario::builtin("free-motion").expect("built-in");
        s.delay = DelayModel::Csv {
            path: "delays.csv".into(),
        };
        s.base_dir = dir.clone();
        let toml = s.standalone_toml();
        let a = cache_key("binary A", &toml, &s).expect("a key");
        assert_ne!(a, cache_key("binary B", &toml, &s).expect("a key"));
        assert_ne!(
            a,
            cache_key("binary A", &(toml.clone() + "\n"), &s).expect("a key")
        );
        std::fs::write(&list, "T_k\n0.06\n").unwrap_or_default();
        assert_ne!(a, cache_key("binary A", &toml, &s).expect("a key"));
        std::fs::remove_file(&list).unwrap_or_default();
        assert_eq!(cache_key("binary A", &toml, &s), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A rewritten binary (a rebuild) has another identity even at the same size and
    /// path; a missing one has none.
    #[test]
    fn a_rebuilt_binary_has_another_identity() {
        let dir = temp("identity");
        let bin = dir.join("teleop-certify");
        std::fs::write(&bin, "build 1").unwrap_or_default();
        let first = binary_identity(&bin).expect("an identity");
        let file = std::fs::File::options().write(true).open(&bin);
        let later = std::time::SystemTime::now() + std::time::Duration::from_secs(5);
        assert!(file.and_then(|f| f.set_modified(later)).is_ok());
        let second = binary_identity(&bin).expect("an identity");
        assert_ne!(first, second);
        assert!(first.contains(&bin.display().to_string()));
        assert_eq!(binary_identity(&dir.join("missing")), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
