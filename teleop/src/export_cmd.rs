//! `teleop export mcap RUN_DIR [--out FILE]`: a run as one MCAP file, for Foxglove,
//! Lichtblick and PlotJuggler.
//!
//! Every message is JSON with a JSON schema, timed on the run's own axis (log time =
//! t in ns from the run's start, so a simulation, a lockstep and a real-time run line
//! up). Channels:
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/master/joint_state`, `/slave<i>/joint_state` | `teleop.JointState`: `t`, `q`, `dq`, `tau`, `f`, `position` | row of `trace.csv` |
//! | `/slave<i>/error` | `teleop.Error`: `t`, `e` (e_i = q_m − (q_si − γ_i)) | row of `trace.csv` |
//! | `/grants` | `teleop.Grant`: `k`, `s_k`, `slave`, `T_k`, `t_k`, `sent`, `fault`, `lost` | line of `grants.csv`, at s_k |
//! | `/tf` | `foxglove.FrameTransforms`: each arm's base, links and tool | every `--pose-every` rows |
//! | `/log` | `foxglove.Log`: outages and safe holds (`summary.json`'s `faults`) | event, at its start |
//! | `/latency/<process>/<metric>` | `teleop.Latency`: `t`, `count`, `p50_us`, `p99_us`, `max_us` | 1 s interval of `<process>.hlog` |
//!
//! A NaN in the trace (a robot with no process at that step) is written as `null`.
//! The arms stand side by side on the world's x axis, 1 m apart, the master first;
//! each link turns about z by its joint angle (the model's forward kinematics).
//!
//! Exit codes: 0 written; 2 the run directory cannot be read (nothing written); 1
//! writing failed.

use crate::merge_cmd::{read_grants, read_scenario};
use mcap::records::MessageHeader;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_common::RobotId;
use teleop_common::config::ArmModel;
use teleop_common::trace::TraceLayout;
use teleop_files::run_dir::RunDir;

/// Arguments of `teleop export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    #[command(subcommand)]
    format: Format,
}

#[derive(Debug, clap::Subcommand)]
enum Format {
    /// The run as an MCAP file (JSON messages with JSON schemas).
    Mcap {
        /// Run directory (`teleop sim`, or a merged testbed run).
        #[arg(value_name = "RUN_DIR")]
        run_dir: PathBuf,
        /// Output file; default RUN_DIR/run.mcap.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Arm poses (`/tf`) every K-th trace row.
        #[arg(long, default_value_t = 10, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
        pose_every: u64,
    },
}

/// The JSON schema of an object whose keys are `fields` (numbers, arrays of
/// numbers or null, strings).
fn schema(title: &str, fields: &[(&str, &str)]) -> Vec<u8> {
    let props: serde_json::Map<String, Value> = fields
        .iter()
        .map(|(name, kind)| {
            let t = match *kind {
                "array" => json!({"type": "array", "items": {"type": ["number", "null"]}}),
                "string" => json!({"type": "string"}),
                "integer" => json!({"type": ["integer", "null"]}),
                _ => json!({"type": ["number", "null"]}),
            };
            (name.to_string(), t)
        })
        .collect();
    json!({"title": title, "type": "object", "properties": props})
        .to_string()
        .into_bytes()
}

/// A number, `null` when not finite (JSON has no NaN).
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn nums(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| num(*x)).collect())
}

/// A time on the run's axis (s) as a log time (ns).
fn ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

fn stamp(t: f64) -> Value {
    let n = ns(t);
    json!({"sec": n / 1_000_000_000, "nsec": n % 1_000_000_000})
}

/// A rotation about z by `a` as a quaternion.
fn about_z(a: f64) -> Value {
    json!({"x": 0.0, "y": 0.0, "z": (a / 2.0).sin(), "w": (a / 2.0).cos()})
}

fn transform(t: f64, parent: &str, child: &str, x: f64, y: f64, angle: f64) -> Value {
    json!({
        "timestamp": stamp(t),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": x, "y": y, "z": 0.0},
        "rotation": about_z(angle),
    })
}

/// Writes messages, channel by channel, in order of log time within each.
struct Out<W: std::io::Write + std::io::Seek> {
    w: mcap::Writer<W>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
    counts: BTreeMap<String, usize>,
}

impl<W: std::io::Write + std::io::Seek> Out<W> {
    fn channel(&mut self, topic: &str, schema_name: &str, schema: &[u8]) -> Result<u16, String> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let s = self
            .w
            .add_schema(schema_name, "jsonschema", schema)
            .map_err(|e| e.to_string())?;
        let id = self
            .w
            .add_channel(s, topic, "json", &BTreeMap::new())
            .map_err(|e| e.to_string())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn write(&mut self, channel: u16, topic: &str, t: f64, msg: &Value) -> Result<(), String> {
        self.sequence += 1;
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: ns(t),
            publish_time: ns(t),
        };
        let data = serde_json::to_vec(msg).map_err(|e| e.to_string())?;
        self.w
            .write_to_known_channel(&header, &data)
            .map_err(|e| e.to_string())?;
        *self.counts.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }
}

/// Runs `teleop export`.
pub fn run(a: ExportArgs) -> Result<(), CliError> {
    let Format::Mcap {
        run_dir,
        out,
        pose_every,
    } = a.format;
    let (dir, s) = read_scenario(&run_dir)?;
    let n = s.n_slaves();
    let layout = TraceLayout {
        dof: s.dof,
        slaves: n,
        task: 2,
    };
    let bad = |e: teleop_files::run_dir::RunDirError| CliError::BadInput(e.to_string());
    let rows = dir
        .number_rows("trace.csv", &layout.header())
        .map_err(bad)?;
    let grants = read_grants(&dir, n)?;
    let summary = dir.summary().ok();
    let out = out.unwrap_or_else(|| run_dir.join("run.mcap"));
    // The file is written beside `out` and renamed over it: `out` must be a regular
    // file or new (a device or a FIFO would be replaced), and so must the temporary.
    let tmp = out.with_extension("mcap.tmp");
    for path in [&out, &tmp] {
        teleop_files::output::check_out_file(path)
            .map_err(|e| CliError::BadInput(e.to_string()))?;
    }
    let written = write(
        &dir,
        &s,
        &layout,
        &rows,
        &grants.log,
        summary.as_ref(),
        pose_every,
        &tmp,
    )
    .and_then(|counts| {
        std::fs::rename(&tmp, &out).map_err(|e| e.to_string())?;
        Ok(counts)
    });
    let counts = written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        CliError::Failed(format!("cannot write {}: {e}", out.display()))
    })?;
    let total: usize = counts.values().sum();
    teleop_cli::outln!(
        "wrote {} ({total} messages on {} channels)",
        out.display(),
        counts.len()
    );
    for (topic, c) in &counts {
        teleop_cli::outln!("  {topic:<34} {c}");
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn write(
    dir: &RunDir,
    s: &teleop_common::config::Scenario,
    layout: &TraceLayout,
    rows: &[Vec<f64>],
    grants: &teleop_files::grants::GrantLog,
    summary: Option<&teleop_files::summary::SummaryFile>,
    pose_every: u64,
    path: &std::path::Path,
) -> Result<BTreeMap<String, usize>, String> {
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(std::io::BufWriter::new(file))
        .map_err(|e| e.to_string())?;
    let mut o = Out {
        w,
        channels: BTreeMap::new(),
        sequence: 0,
        counts: BTreeMap::new(),
    };
    let n = layout.dof;
    let joint_schema = schema(
        "teleop.JointState",
        &[
            ("t", "number"),
            ("q", "array"),
            ("dq", "array"),
            ("tau", "array"),
            ("f", "array"),
            ("position", "array"),
        ],
    );
    let error_schema = schema("teleop.Error", &[("t", "number"), ("e", "array")]);
    let tf_schema = json!({
        "title": "foxglove.FrameTransforms",
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": {"type": "object"}}}
    })
    .to_string()
    .into_bytes();
    let robots: Vec<RobotId> = RobotId::all(layout.slaves).collect();
    let lengths: Vec<(f64, f64)> = robots
        .iter()
        .map(|r| {
            let arm = match r {
                RobotId::Master => &s.master.arm,
                RobotId::Slave(i) => &s.slaves[i - 1].arm,
            };
            match arm {
                ArmModel::Planar2Link(p) => (p.l1, p.l2),
            }
        })
        .collect();
    let block = |r: RobotId| match r {
        RobotId::Master => layout.master(),
        RobotId::Slave(i) => layout.slave(i - 1),
    };
    for (row_no, row) in rows.iter().enumerate() {
        let t = row[0];
        for r in &robots {
            let off = block(*r);
            let topic = format!("/{}/joint_state", r.name());
            let c = o.channel(&topic, "teleop.JointState", &joint_schema)?;
            let msg = json!({
                "t": t,
                "q": nums(&row[off..off + n]),
                "dq": nums(&row[off + layout.dq()..][..n]),
                "tau": nums(&row[off + layout.tau()..][..n]),
                "f": nums(&row[off + layout.force()..][..n]),
                "position": nums(&row[off + layout.position()..][..layout.task]),
            });
            o.write(c, &topic, t, &msg)?;
            if let RobotId::Slave(i) = r {
                let topic = format!("/{}/error", r.name());
                let c = o.channel(&topic, "teleop.Error", &error_schema)?;
                let e = layout.slave(i - 1) + layout.error();
                o.write(c, &topic, t, &json!({"t": t, "e": nums(&row[e..e + n])}))?;
            }
        }
        if (row_no as u64).is_multiple_of(pose_every) {
            let mut transforms = Vec::new();
            for (k, r) in robots.iter().enumerate() {
                let off = block(*r);
                let (q1, q2) = (row[off], row[off + 1]);
                if !(q1.is_finite() && q2.is_finite()) {
                    continue;
                }
                let name = r.name();
                let (l1, l2) = lengths[k];
                let f = |part: &str| format!("{name}/{part}");
                transforms.push(transform(t, "world", &f("base"), k as f64, 0.0, 0.0));
                transforms.push(transform(t, &f("base"), &f("link1"), 0.0, 0.0, q1));
                transforms.push(transform(t, &f("link1"), &f("link2"), l1, 0.0, q2));
                transforms.push(transform(t, &f("link2"), &f("tool"), l2, 0.0, 0.0));
            }
            let c = o.channel("/tf", "foxglove.FrameTransforms", &tf_schema)?;
            o.write(c, "/tf", t, &json!({ "transforms": transforms }))?;
        }
    }
    let grant_schema = schema(
        "teleop.Grant",
        &[
            ("k", "integer"),
            ("s_k", "number"),
            ("slave", "integer"),
            ("T_k", "number"),
            ("t_k", "number"),
            ("sent", "number"),
            ("fault", "string"),
            ("lost", "array"),
        ],
    );
    for r in grants.records() {
        let c = o.channel("/grants", "teleop.Grant", &grant_schema)?;
        let lost: Vec<Value> = grants
            .lost_at(r.grant.k)
            .iter()
            .enumerate()
            .filter(|(_, l)| **l)
            .map(|(i, _)| json!(RobotId::from_index(i).name()))
            .collect();
        let msg = json!({
            "k": r.grant.k,
            "s_k": r.s_k(),
            "slave": r.slave_number(),
            "T_k": r.delay(),
            "t_k": r.t_k(),
            "sent": r.sent(),
            "fault": r.grant.fault.as_str(),
            "lost": lost,
        });
        o.write(c, "/grants", r.s_k(), &msg)?;
    }
    let log_schema = json!({
        "title": "foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": {"type": "object"},
            "level": {"type": "integer"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"}
        }
    })
    .to_string()
    .into_bytes();
    let mut events: Vec<(f64, String, String)> = Vec::new();
    if let Some(f) = summary.map(|x| &x.run.faults) {
        for o in &f.outages {
            let to = o.to.map_or("the end".to_string(), |t| format!("{t} s"));
            events.push((
                o.from,
                o.robot.clone(),
                format!(
                    "{} lost from {} s to {to} (the network heard nothing)",
                    o.robot, o.from
                ),
            ));
        }
        for h in &f.safe_holds {
            for span in &h.spans {
                let to = span.to.map_or("the end".to_string(), |t| format!("{t} s"));
                events.push((
                    span.from,
                    h.robot.clone(),
                    format!("{} in safe hold from {} s to {to}", h.robot, span.from),
                ));
            }
        }
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (t, name, message) in events {
        let c = o.channel("/log", "foxglove.Log", &log_schema)?;
        let msg = json!({
            "timestamp": stamp(t),
            "level": 3,
            "message": message,
            "name": name,
            "file": "summary.json",
            "line": 0
        });
        o.write(c, "/log", t, &msg)?;
    }
    let latency_schema = schema(
        "teleop.Latency",
        &[
            ("t", "number"),
            ("count", "integer"),
            ("p50_us", "number"),
            ("p99_us", "number"),
            ("max_us", "number"),
        ],
    );
    for (stem, metric, t, h) in latency_intervals(dir) {
        let topic = format!("/latency/{stem}/{metric}");
        let c = o.channel(&topic, "teleop.Latency", &latency_schema)?;
        let us = |v: u64| v as f64 / 1000.0;
        let msg = json!({
            "t": t,
            "count": h.len(),
            "p50_us": us(h.value_at_quantile(0.5)),
            "p99_us": us(h.value_at_quantile(0.99)),
            "max_us": us(h.max()),
        });
        o.write(c, &topic, t, &msg)?;
    }
    o.w.finish().map_err(|e| e.to_string())?;
    Ok(o.counts)
}

/// Every 1 s interval of every `<stem>.hlog` in the run directory, by process:
/// (stem, metric, start in s, histogram).
fn latency_intervals(dir: &RunDir) -> Vec<(String, String, f64, hdrhistogram::Histogram<u64>)> {
    let Ok(entries) = std::fs::read_dir(dir.path()) else {
        return Vec::new();
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".hlog"))
        .collect();
    names.sort();
    let mut out = Vec::new();
    for name in names {
        let stem = name.trim_end_matches(".hlog").to_string();
        let intervals = std::fs::read(dir.file(&name))
            .ok()
            .and_then(|b| teleop_files::hdr::read_hlog_intervals(&b).ok())
            .unwrap_or_default();
        for i in intervals {
            out.push((stem.clone(), i.tag, i.start_s, i.histogram));
        }
    }
    out
}
