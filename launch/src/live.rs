//! The launcher's live status line: during a real-time run, a thread of its own
//! reads the run's telemetry (`teleop_runtime::telemetry`) and prints each second's
//! [`TelemetryMsg::status_line`](teleop_runtime::wire::TelemetryMsg::status_line) on
//! the terminal (stderr), as `scripts/run.sh` shows it unless `--quiet`. A reader
//! like `teleop top`: it never creates the service and never holds the run up.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use teleop_runtime::transport::{TelemetryReader, live_node, node_name};

/// How often the thread looks for the service, then for a new second.
const POLL: Duration = Duration::from_millis(100);

/// The status line's thread; stopped and joined on drop.
pub struct StatusLine {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StatusLine {
    /// Starts printing run `prefix`'s seconds as they come, each line led by `who`
    /// (`teleop-launch`). Without a thread (none could be made) it prints nothing.
    pub fn start(prefix: &str, who: &'static str) -> StatusLine {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let prefix = prefix.to_string();
        let thread = std::thread::Builder::new()
            .name("status-line".into())
            .spawn(move || print_seconds(&prefix, who, &flag))
            .ok();
        StatusLine { stop, thread }
    }
}

impl Drop for StatusLine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn print_seconds(prefix: &str, who: &str, stop: &AtomicBool) {
    let scheduler = node_name(prefix, "scheduler");
    let mut reader = None;
    let mut next_alive = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        match &reader {
            // A reader that cannot be made leaves the run without its line, no more.
            None => reader = TelemetryReader::open(prefix, "launcher").ok().flatten(),
            Some(r) => {
                if let Ok(Some(m)) = r.latest() {
                    teleop_cli::say!("{who}: {}", m.status_line());
                }
                if Instant::now() >= next_alive {
                    next_alive = Instant::now() + Duration::from_millis(500);
                    if live_node(&scheduler, None).is_none() {
                        // The run is over: our port must not keep its service.
                        return;
                    }
                }
            }
        }
        std::thread::sleep(POLL);
    }
}
