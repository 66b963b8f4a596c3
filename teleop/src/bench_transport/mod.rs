//! `teleop bench transport`: the latency of the transports the testbed can use,
//! measured on their own, between two processes — iceoryx2 shared memory
//! ([`iox`]), UDP loopback ([`udp`]) and a Unix stream socket ([`uds`]), each
//! busy-polled and event-driven ([`Mode`]), at payloads from 64 B to 1 MiB. The
//! testbed's own runs (`scripts/bench.sh`) see a transport through a 1 kHz loop
//! on a shared CPU; this is the transport alone, so that its floor and its growth
//! with the payload can be told apart from the loop's wake-ups.
//!
//! How: for each case the measuring process (this one) re-executes its own binary
//! as the echo peer (`teleop bench transport-echo`, hidden), which sends back every
//! message it gets. The measuring end sends a message stamped with its sequence
//! number and send time, waits for the echo, and records half the round trip in an
//! HdrHistogram: both stamps are its own clock, so no clock is compared across
//! processes. A handshake and warm-up round trips come first; the recorded round
//! trips fill the case's share of `--duration`. Nothing is allocated per round
//! trip: the messages, buffers and the histogram are made when the case starts.
//!
//! The peer dies with this process: it asks the kernel for SIGKILL when its parent
//! ends (`PR_SET_PDEATHSIG`), and exits on its own after 10 s without a message.
//! The iceoryx2 services are named `teleop/<prefix>/bench/<case>/…` (default
//! prefix `bench-<pid>`); both ends drop their ports and nodes at the end of each
//! case, and the runtime's dead-node clean-up runs before and after, so a run that
//! was killed leaves nothing behind the next one.
//!
//! A benchmark, not a test: nothing here asserts a time. Exit codes: 0 printed,
//! 1 a case failed (its peer died, a transport refused), 2 bad flags.

mod iox;
mod link;
mod report;
mod udp;
mod uds;

use link::{Case, HEADER, Header, Link, LinkError, Mode, STOP, Transport};
use report::Measured;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use teleop_cli::{CliError, out, outln, say};
use teleop_runtime::transport::{ServiceNames, cleanup_dead_nodes, live_node, services_of_run};

/// The largest payload (1 MiB).
const MAX_PAYLOAD: usize = 1 << 20;
/// The longest `--duration` (s).
const MAX_DURATION_S: f64 = 3600.0;
/// How long the peer may take to start and answer its first message.
const STARTUP: Duration = Duration::from_secs(10);
/// How long a round trip may take on a link that cannot lose a message before the
/// peer is taken for gone; and, on UDP, how long lost round trips may follow one
/// another.
const PEER_SILENT: Duration = Duration::from_secs(5);
/// How long a UDP round trip may take before it is counted as lost.
const LOSS_WAIT: Duration = Duration::from_millis(100);
/// The echo peer exits after this long without a message.
const ECHO_IDLE: Duration = Duration::from_secs(10);
/// Round trips of a case at least, however short its share of `--duration`.
const MIN_WARMUP: u64 = 10;
const MIN_RECORDED: u64 = 10;

/// Arguments of `teleop bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Debug, clap::Subcommand)]
enum BenchCommand {
    /// One-way latency (round trip / 2) of iceoryx2, UDP loopback and a Unix socket
    /// between two processes, busy-polled and event-driven, 64 B to 1 MiB.
    Transport(TransportArgs),
    /// The echo peer that `teleop bench transport` starts (internal).
    #[command(hide = true)]
    TransportEcho(EchoArgs),
}

/// Arguments of `teleop bench transport`.
#[derive(Debug, clap::Args)]
pub struct TransportArgs {
    /// Seconds for the whole benchmark, shared evenly by the cases (start-up of each
    /// case's peer included).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 15.0,
        allow_negative_numbers = true
    )]
    duration: f64,
    /// Print `{"results": [...]}` on stdout (and nothing else) instead of the table.
    #[arg(long)]
    json: bool,
    /// Payload sizes, comma-separated: bytes, or with a K (KiB) or M (MiB) suffix;
    /// 16 B to 1 MiB.
    #[arg(
        long,
        value_name = "SIZES",
        default_value = "64,112,1K,16K,64K,256K,1M"
    )]
    payloads: String,
    /// Transports, comma-separated: iceoryx2, udp, uds.
    #[arg(long, value_name = "LIST", default_value = "iceoryx2,udp,uds")]
    transports: String,
    /// Receive modes, comma-separated: busy (poll), event (sleep until woken).
    #[arg(long, value_name = "LIST", default_value = "busy,event")]
    modes: String,
    /// Run prefix of the iceoryx2 services (`teleop/<P>/bench/...`) and the Unix
    /// sockets; default `bench-<pid>`.
    #[arg(long, value_name = "P")]
    prefix: Option<String>,
}

/// Arguments of the hidden `teleop bench transport-echo`.
#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    #[arg(long)]
    transport: String,
    #[arg(long)]
    mode: String,
    #[arg(long)]
    payload: String,
    #[arg(long)]
    prefix: String,
    /// Where the measuring end is (a service name, an IP:PORT, a socket name).
    #[arg(long)]
    address: String,
    /// pid of the measuring process: the echo ends if it is not its parent.
    #[arg(long)]
    parent: u32,
}

/// Runs `teleop bench`.
pub fn run(a: BenchArgs) -> Result<(), CliError> {
    match a.command {
        BenchCommand::Transport(t) => run_transport(t),
        BenchCommand::TransportEcho(e) => echo(e),
    }
}

/// The validated flags.
struct Plan {
    cases: Vec<Case>,
    duration: Duration,
    duration_s: f64,
    prefix: String,
}

/// Each of `value`'s comma-separated items among `all` (by `name`), in the order
/// given, once each; an error naming `flag` otherwise.
fn parse_names<T: Copy + PartialEq>(
    flag: &str,
    value: &str,
    all: &[T],
    name: fn(T) -> &'static str,
) -> Result<Vec<T>, CliError> {
    let allowed = all.iter().map(|t| name(*t)).collect::<Vec<_>>().join(", ");
    let mut picked = Vec::new();
    for item in value.split(',') {
        let t = all
            .iter()
            .copied()
            .find(|t| name(*t) == item.trim())
            .ok_or_else(|| {
                CliError::BadInput(format!(
                    "{flag} `{value}`: `{item}` is not one of {allowed} (a comma-separated list)"
                ))
            })?;
        if !picked.contains(&t) {
            picked.push(t);
        }
    }
    Ok(picked)
}

/// One payload size: bytes, or a number with a K/KiB or M/MiB suffix.
fn parse_size(item: &str) -> Option<usize> {
    let item = item.trim();
    let (digits, unit) = match item.find(|c: char| !c.is_ascii_digit()) {
        Some(i) => item.split_at(i),
        None => (item, ""),
    };
    let unit = match unit.trim() {
        "" | "B" => 1,
        "K" | "k" | "KiB" => 1 << 10,
        "M" | "MiB" => 1 << 20,
        _ => return None,
    };
    digits.parse::<usize>().ok()?.checked_mul(unit)
}

/// `--payloads`: every size within [HEADER, MAX_PAYLOAD], in the order given, once
/// each.
fn parse_payloads(value: &str) -> Result<Vec<usize>, CliError> {
    let mut sizes = Vec::new();
    for item in value.split(',') {
        let size = parse_size(item)
            .filter(|s| (HEADER..=MAX_PAYLOAD).contains(s))
            .ok_or_else(|| {
                CliError::BadInput(format!(
                    "--payloads `{value}`: `{item}` is not a payload size (allowed: {HEADER} to \
                     {MAX_PAYLOAD} bytes, as bytes or with a K or M suffix, comma-separated)"
                ))
            })?;
        if !sizes.contains(&size) {
            sizes.push(size);
        }
    }
    Ok(sizes)
}

impl Plan {
    /// The cases and settings `a` asks for, or the first bad flag.
    fn new(a: &TransportArgs) -> Result<Plan, CliError> {
        if !(a.duration > 0.0 && a.duration <= MAX_DURATION_S) {
            return Err(CliError::BadInput(format!(
                "--duration `{}`: allowed: more than 0 and at most {MAX_DURATION_S} seconds",
                a.duration
            )));
        }
        let payloads = parse_payloads(&a.payloads)?;
        let transports = parse_names(
            "--transports",
            &a.transports,
            &Transport::ALL,
            Transport::name,
        )?;
        let modes = parse_names("--modes", &a.modes, &Mode::ALL, Mode::name)?;
        let prefix = a
            .prefix
            .clone()
            .unwrap_or_else(|| format!("bench-{}", std::process::id()));
        ServiceNames::new(&prefix).map_err(|e| CliError::BadInput(e.to_string()))?;
        // Interleaved: the transports of one payload and mode run back to back, so
        // that a drift of the machine touches them alike.
        let mut cases = Vec::new();
        for &mode in &modes {
            for &payload in &payloads {
                for &transport in &transports {
                    cases.push(Case {
                        transport,
                        mode,
                        payload,
                    });
                }
            }
        }
        Ok(Plan {
            cases,
            duration: Duration::from_secs_f64(a.duration),
            duration_s: a.duration,
            prefix,
        })
    }

    /// Whether a case uses iceoryx2.
    fn uses_iceoryx2(&self) -> bool {
        self.cases
            .iter()
            .any(|c| c.transport == Transport::Iceoryx2)
    }
}

/// Runs `teleop bench transport`.
fn run_transport(a: TransportArgs) -> Result<(), CliError> {
    let plan = Plan::new(&a)?;
    teleop_runtime::init();
    if plan.uses_iceoryx2() {
        cleanup_dead_nodes();
        if let Some(pid) = live_node(&iox::ping_node(&plan.prefix), None) {
            return Err(CliError::BadInput(format!(
                "--prefix `{}` is in use by a live `teleop bench transport` (pid {pid}); pick another --prefix",
                plan.prefix
            )));
        }
    }
    say!(
        "teleop bench transport: {} cases in about {} s (prefix {})",
        plan.cases.len(),
        plan.duration_s,
        plan.prefix
    );
    let results = run_cases(&plan);
    let left = match plan.uses_iceoryx2() {
        true => {
            cleanup_dead_nodes();
            services_of_run(&plan.prefix)
        }
        false => Vec::new(),
    };
    let results = results?;
    if !left.is_empty() {
        return Err(CliError::Failed(format!(
            "iceoryx2 services left behind: {}",
            left.join(", ")
        )));
    }
    for m in results.iter().filter(|m| m.lost > 0) {
        say!(
            "teleop bench transport: {}: {} round trips lost (a datagram dropped), not counted",
            m.case,
            m.lost
        );
    }
    match a.json {
        true => outln!("{}", report::json(&results)),
        false => out!("{}", report::markdown(&results, plan.duration_s)),
    }
    Ok(())
}

/// Every case in turn, each given an even share of the time left.
fn run_cases(plan: &Plan) -> Result<Vec<Measured>, CliError> {
    let clock = Instant::now();
    let end = clock + plan.duration;
    let mut results = Vec::with_capacity(plan.cases.len());
    for (i, case) in plan.cases.iter().enumerate() {
        let left = end.saturating_duration_since(Instant::now());
        let budget = left / (plan.cases.len() - i) as u32;
        results.push(run_case(case, plan, budget, clock)?);
    }
    Ok(results)
}

/// The echo peer of one case, killed and reaped if still running when dropped.
struct Peer {
    child: Child,
}

impl Peer {
    /// Starts this binary as the echo peer of `case`, the measuring end at `address`.
    fn start(case: &Case, prefix: &str, address: &str) -> Result<Peer, CliError> {
        let exe = std::env::current_exe()
            .map_err(|e| CliError::Failed(format!("cannot locate the teleop binary: {e}")))?;
        let child = Command::new(&exe)
            .args(["bench", "transport-echo", "--transport"])
            .arg(case.transport.name())
            .arg("--mode")
            .arg(case.mode.name())
            .arg("--payload")
            .arg(case.payload.to_string())
            .arg("--prefix")
            .arg(prefix)
            .arg("--address")
            .arg(address)
            .arg("--parent")
            .arg(std::process::id().to_string())
            .stdin(Stdio::null())
            // stdout is the report's alone.
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| CliError::Failed(format!("cannot start {}: {e}", exe.display())))?;
        Ok(Peer { child })
    }

    /// How the peer ended, if it has.
    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        match self.child.try_wait() {
            Ok(status) => status,
            // It cannot be waited for: take it as gone.
            Err(_) => Some(std::process::ExitStatus::default()),
        }
    }

    /// Waits (at most `within`) for the peer to exit after its stop message; an
    /// error unless it exited with 0.
    fn finish(mut self, within: Duration) -> Result<(), String> {
        let until = Instant::now() + within;
        loop {
            if let Some(status) = self.exited() {
                return match status.success() {
                    true => Ok(()),
                    false => Err(format!("the echo peer ended with {status}")),
                };
            }
            if Instant::now() >= until {
                return Err(format!(
                    "the echo peer did not exit within {within:?} of its stop message (killed)"
                ));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// What became of the peer, for an error message. A peer that just died may
    /// have closed its sockets a moment before it can be waited for: give it that
    /// moment.
    fn fate(&mut self) -> String {
        let until = Instant::now() + Duration::from_millis(500);
        while self.exited().is_none() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        match self.exited() {
            Some(status) => format!(" (the echo peer ended with {status}; its error is above)"),
            None => String::new(),
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Round trips of one link, stamped on one clock.
struct Pinger {
    link: Box<dyn Link>,
    clock: Instant,
    seq: u64,
    /// How long an answer may take (see [`LOSS_WAIT`], [`PEER_SILENT`]).
    wait: Duration,
}

impl Pinger {
    /// Nanoseconds since the run started.
    fn now_ns(&self) -> u64 {
        self.clock.elapsed().as_nanos() as u64
    }

    /// One round trip: its duration (ns), or `None` if the answer did not come
    /// within `wait` (a lost UDP datagram).
    fn round_trip(&mut self) -> Result<Option<u64>, LinkError> {
        self.seq += 1;
        let sent = self.now_ns();
        self.link.send(Header {
            seq: self.seq,
            stamp_ns: sent,
        })?;
        let until = Instant::now() + self.wait;
        loop {
            match self.link.recv(until)? {
                Some(h) if h.seq == self.seq => {
                    let back = self.now_ns();
                    if h.stamp_ns != sent {
                        return Err(LinkError::failed(
                            "echo",
                            format!(
                                "round trip {} came back stamped {} ns, not {sent} ns",
                                h.seq, h.stamp_ns
                            ),
                        ));
                    }
                    return Ok(Some(back.saturating_sub(sent)));
                }
                // A late answer to an earlier message (a repeated hello, a round
                // trip taken for lost).
                Some(_) => continue,
                None => return Ok(None),
            }
        }
    }

    /// Sends a hello (sequence 0), again after each wait that grows, where the
    /// link allows it ([`Link::repeat_hello`]), until one comes back: the peer's
    /// ports are connected and it is answering.
    fn handshake(&mut self, peer: &mut Peer) -> Result<(), CliError> {
        let until = Instant::now() + STARTUP;
        let mut wait = Duration::from_millis(10);
        let repeat = self.link.repeat_hello();
        let mut first = true;
        loop {
            let hello = Header {
                seq: 0,
                stamp_ns: self.now_ns(),
            };
            if first || repeat {
                self.link
                    .send(hello)
                    .map_err(|e| CliError::Failed(format!("{e}{}", peer.fate())))?;
                first = false;
            }
            let answer_by = Instant::now() + wait;
            loop {
                match self.link.recv(answer_by) {
                    Ok(Some(h)) if h.seq == 0 => return Ok(()),
                    Ok(Some(_)) => continue,
                    Ok(None) => break,
                    Err(e) => return Err(CliError::Failed(format!("{e}{}", peer.fate()))),
                }
            }
            if let Some(status) = peer.exited() {
                return Err(CliError::Failed(format!(
                    "the echo peer ended with {status} before answering (its error is above)"
                )));
            }
            if Instant::now() >= until {
                return Err(CliError::Failed(format!(
                    "the echo peer did not answer within {STARTUP:?}"
                )));
            }
            wait = (wait * 2).min(Duration::from_millis(200));
        }
    }
}

/// One case: start the peer, handshake, warm up, record until its budget is spent
/// (at least [`MIN_RECORDED`] round trips), stop the peer.
fn run_case(
    case: &Case,
    plan: &Plan,
    budget: Duration,
    clock: Instant,
) -> Result<Measured, CliError> {
    let started = Instant::now();
    let failed =
        |e: LinkError, peer: &mut Peer| CliError::Failed(format!("{case}: {e}{}", peer.fate()));
    let listening = case
        .transport
        .listen(case, &plan.prefix)
        .map_err(|e| CliError::Failed(format!("{case}: {e}")))?;
    let mut peer = Peer::start(case, &plan.prefix, &listening.address())?;
    let link = match listening.connect(started + STARTUP, &mut || peer.exited().is_some()) {
        Ok(link) => link,
        Err(e) => return Err(failed(e, &mut peer)),
    };
    let lossy = link.lossy();
    let mut p = Pinger {
        link,
        clock,
        seq: 0,
        wait: if lossy { LOSS_WAIT } else { PEER_SILENT },
    };
    p.handshake(&mut peer)
        .map_err(|e| CliError::Failed(format!("{case}: {e}")))?;

    let end = started + budget;
    let warm_until = Instant::now() + end.saturating_duration_since(Instant::now()) / 10;
    let mut hist = teleop_files::hdr::histogram();
    let (mut warm, mut lost) = (0u64, 0u64);
    let mut silent_since: Option<Instant> = None;
    loop {
        let warming = warm < MIN_WARMUP || Instant::now() < warm_until;
        if !warming && hist.len() >= MIN_RECORDED && Instant::now() >= end {
            break;
        }
        match p.round_trip() {
            Ok(Some(rtt)) => {
                silent_since = None;
                match warming {
                    true => warm += 1,
                    false => hist.saturating_record((rtt / 2).max(1)),
                }
            }
            Ok(None) => {
                let since = *silent_since.get_or_insert_with(Instant::now);
                if !lossy || peer.exited().is_some() || since.elapsed() > PEER_SILENT {
                    return Err(CliError::Failed(format!(
                        "{case}: the echo peer did not answer round trip {} within {:?}{}",
                        p.seq,
                        if lossy { PEER_SILENT } else { p.wait },
                        peer.fate()
                    )));
                }
                lost += u64::from(!warming);
            }
            Err(e) => return Err(failed(e, &mut peer)),
        }
    }

    // Stop the peer (three times where a message can be lost; errors after the
    // first do not matter: the peer may be gone already).
    let stop = Header {
        seq: STOP,
        stamp_ns: 0,
    };
    p.link.send(stop).map_err(|e| failed(e, &mut peer))?;
    if lossy {
        for _ in 0..2 {
            let _ = p.link.send(stop);
        }
    }
    drop(p);
    peer.finish(Duration::from_secs(2))
        .map_err(|e| CliError::Failed(format!("{case}: {e}")))?;
    Ok(Measured {
        case: *case,
        p50_ns: hist.value_at_quantile(0.5),
        p99_ns: hist.value_at_quantile(0.99),
        p999_ns: hist.value_at_quantile(0.999),
        round_trips: hist.len(),
        lost,
    })
}

/// Runs the echo peer: joins the measuring end and sends back every message until
/// the stop message, or until [`ECHO_IDLE`] passes without one.
fn echo(a: EchoArgs) -> Result<(), CliError> {
    // SAFETY: prctl(2) with PR_SET_PDEATHSIG takes a signal number and no memory;
    // the unused arguments are zero, as the call requires.
    let armed = unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        )
    };
    if armed != 0 {
        return Err(CliError::Failed(format!(
            "bench transport-echo: cannot ask to die with the parent: {}",
            std::io::Error::last_os_error()
        )));
    }
    // The parent may have ended before the request took effect.
    if std::os::unix::process::parent_id() != a.parent {
        return Err(CliError::Failed(format!(
            "bench transport-echo: the measuring process {} is gone",
            a.parent
        )));
    }
    teleop_runtime::init();
    let one = |flag: &str, value: &str| match value.contains(',') {
        true => Err(CliError::BadInput(format!(
            "{flag} `{value}`: one value only"
        ))),
        false => Ok(()),
    };
    one("--transport", &a.transport)?;
    one("--mode", &a.mode)?;
    let transport = parse_names(
        "--transport",
        &a.transport,
        &Transport::ALL,
        Transport::name,
    )?[0];
    let mode = parse_names("--mode", &a.mode, &Mode::ALL, Mode::name)?[0];
    let payload = parse_payloads(&a.payload)?[0];
    ServiceNames::new(&a.prefix).map_err(|e| CliError::BadInput(e.to_string()))?;
    let case = Case {
        transport,
        mode,
        payload,
    };
    let failed = |e: LinkError| CliError::Failed(format!("bench transport-echo ({case}): {e}"));
    let mut link = case
        .transport
        .join(&case, &a.prefix, &a.address)
        .map_err(failed)?;
    loop {
        match link.recv(Instant::now() + ECHO_IDLE).map_err(failed)? {
            Some(h) if h.seq == STOP => return Ok(()),
            Some(h) => link.send(h).map_err(failed)?,
            None => {
                return Err(CliError::Failed(format!(
                    "bench transport-echo ({case}): no message for {ECHO_IDLE:?}, the measuring process is gone or stalled"
                )));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sizes read as bytes or with binary suffixes; out-of-range and malformed ones
    /// are refused naming the flag and the value.
    #[test]
    fn payloads_parse_and_refuse() {
        assert_eq!(
            parse_payloads("64, 112,1K,16KiB,1M").ok(),
            Some(vec![64, 112, 1024, 16384, 1 << 20])
        );
        assert_eq!(parse_payloads("64,64").ok(), Some(vec![64]));
        for bad in ["0", "15", "2M", "", "1G", "x", "64,"] {
            match parse_payloads(bad) {
                Err(CliError::BadInput(m)) => assert!(m.starts_with("--payloads `"), "{m}"),
                other => panic!("{bad}: {other:?}"),
            }
        }
    }

    /// Names are matched exactly, kept in the order given, once each.
    #[test]
    fn names_parse_and_refuse() {
        let m = parse_names("--modes", "event,busy,event", &Mode::ALL, Mode::name);
        assert_eq!(m.ok(), Some(vec![Mode::Event, Mode::Busy]));
        match parse_names("--modes", "nope", &Mode::ALL, Mode::name) {
            Err(CliError::BadInput(m)) => {
                assert_eq!(
                    m,
                    "--modes `nope`: `nope` is not one of busy, event (a comma-separated list)"
                );
            }
            other => panic!("{other:?}"),
        }
    }
}
