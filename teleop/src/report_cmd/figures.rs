//! The report's figures, built from a run's data: the paper's figures from the trace,
//! the grant timeline, the latency percentile curves, and the comparison of two runs.

use super::data::{Hgrm, Latencies, MAX_ERROR, Run, Trace, mean_qs, neg_mean_fs};
use super::figure::{Bar, Figure, Panel, Scale, Series, Style};
use super::markdown::num;
use plotters::style::RGBColor;
use teleop_common::config::Scenario;
use teleop_common::force::ForceProfile;
use teleop_files::grants::GrantRecord;

/// The master's colour in every figure.
const MASTER: RGBColor = RGBColor(0, 0, 0);
/// The derived series (formation centre, −mean f_s).
const DERIVED: RGBColor = RGBColor(200, 30, 30);

/// Slave colours (Tableau 10 without red and black, which the master and the derived
/// series use), cycling for N > 8.
const SLAVES: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
];

/// Colour of slave `i` (from 1).
pub fn slave_color(i: usize) -> RGBColor {
    SLAVES[(i + SLAVES.len() - 1) % SLAVES.len()]
}

/// Legend entry of slave `i` of `n`: past eight slaves the colours repeat and a
/// legend of dozens of rows would cover the plot, so only the first is named, for all.
fn slave_label(prefix: &str, i: usize, n: usize) -> Option<String> {
    if n <= SLAVES.len() {
        Some(format!("{prefix}{i}"))
    } else if i == 1 {
        Some(format!("{prefix}1 … {prefix}{n} (colours repeat)"))
    } else {
        None
    }
}

const TIME: &str = "t (s)";

/// The sub-figure letter of joint j (from 1), as the paper captions its panels:
/// `(a) `, `(b) `, ….
pub fn joint_letter(j: usize) -> String {
    u8::try_from((j.max(1) - 1) % 26)
        .ok()
        .map(|k| format!("({}) ", char::from(b'a' + k)))
        .unwrap_or_default()
}

fn pts(t: &Trace, name: &str) -> Vec<(f64, f64)> {
    t.series(name).to_vec()
}

/// One panel per joint j with the master's column `m_j`, each slave's `s<i>_j`, and
/// optionally a derived series.
fn per_joint(
    t: &Trace,
    title: &str,
    y_label: &str,
    master: Option<(&str, &str)>,
    slave: (&str, &str),
    derived: Option<(&dyn Fn(usize) -> String, &str)>,
) -> Vec<Panel> {
    (1..=t.dof)
        .map(|j| {
            let mut p = Panel::new(
                format!("{}{title}, joint {j}", joint_letter(j)),
                TIME,
                y_label.replace("{j}", &j.to_string()),
            );
            p.distinguish = true;
            for i in 1..=t.slaves {
                p.series.push(Series {
                    label: slave_label(slave.1, i, t.slaves),
                    points: pts(t, &format!("{}{i}_{j}", slave.0)),
                    color: slave_color(i),
                    style: Style::Line(1),
                });
            }
            if let Some((col, label)) = master {
                p.series.push(Series::new(
                    label,
                    pts(t, &format!("{col}_{j}")),
                    MASTER,
                    Style::Line(2),
                ));
            }
            if let Some((name, label)) = derived {
                p.series.push(Series::new(
                    label,
                    pts(t, &name(j)),
                    DERIVED,
                    Style::Dashed(2),
                ));
            }
            p
        })
        .collect()
}

/// The figures drawn from `trace.csv`: positions with the formation centre, errors,
/// velocities, end-effector positions, and the forces when there was wall contact.
pub fn trace_figures(t: &Trace, label: &str, prefix: &str) -> Vec<Figure> {
    // One panel per joint (or axis), side by side as the paper's (a) and (b).
    let fig = |stem: &str, title: String, panels: Vec<Panel>| Figure {
        columns: 2,
        stem: format!("{prefix}{stem}"),
        title,
        panels,
    };
    let mut out = vec![
        fig(
            "positions",
            format!("{label}: joint positions of master and slaves"),
            per_joint(
                t,
                "Joint positions",
                "q_{j} (rad)",
                Some(("qm", "master q_m")),
                ("qs", "slave q_s"),
                Some((&mean_qs, "formation centre: mean_i q_si")),
            ),
        ),
        fig(
            "errors",
            format!("{label}: position errors e_i = q_m − (q_si − γ_i)"),
            per_joint(
                t,
                "Position errors",
                "e_i{j} (rad)",
                None,
                ("e", "e_"),
                None,
            ),
        ),
        fig(
            "velocities",
            format!("{label}: joint velocities"),
            per_joint(
                t,
                "Joint velocities",
                "dq_{j}/dt (rad/s)",
                Some(("dqm", "master")),
                ("dqs", "slave "),
                None,
            ),
        ),
    ];
    if t.task > 0 {
        let axes = ["x", "y", "z"];
        let panels = (1..=t.task)
            .map(|k| {
                let axis = axes.get(k - 1).copied().unwrap_or("coordinate");
                let mut p = Panel::new(
                    format!("End-effector {axis} position"),
                    TIME,
                    format!("{axis} (m)"),
                );
                for i in 1..=t.slaves {
                    p.series.push(Series {
                        label: slave_label("slave ", i, t.slaves),
                        points: pts(t, &format!("ps{i}_{k}")),
                        color: slave_color(i),
                        style: Style::Line(1),
                    });
                }
                p.series.push(Series::new(
                    "master",
                    pts(t, &format!("pm_{k}")),
                    MASTER,
                    Style::Line(2),
                ));
                p
            })
            .collect();
        out.push(fig(
            "end_effector",
            format!("{label}: end-effector positions"),
            panels,
        ));
    }
    if t.has_wall_forces {
        out.push(fig(
            "forces",
            format!("{label}: external torques, f_m against −mean_i f_si (Theorem 1, claim 4)"),
            per_joint(
                t,
                "External torques",
                "torque, joint {j} (N·m)",
                Some(("fm", "master f_m")),
                ("fs", "wall on slave "),
                Some((&neg_mean_fs, "−mean_i f_si")),
            ),
        ));
    }
    out
}

/// The forces in newtons, as the paper plots its scenarios' input: the operator's
/// F(t) on the master's end-effector along +y (`master.force`, the force behind f_m
/// = J_mᵀ [0, 1]ᵀ F(t)) and, with a wall, the wall's force on each slave's
/// end-effector, −k_w (y − y_w)⁺ at the trace's y. `None` for free motion.
pub fn force_figure(t: &Trace, s: &Scenario, label: &str, prefix: &str) -> Option<Figure> {
    if s.master.force == ForceProfile::None && s.wall.is_none() {
        return None;
    }
    let times: Vec<f64> = t.series("qm_1").iter().map(|p| p.0).collect();
    let mut input = Panel::new("(a) Operator's force on the master", TIME, "F(t) (N)");
    input.series.push(Series::new(
        "operator's force F(t) on the master",
        times.iter().map(|&x| (x, s.master.force.at(x))).collect(),
        MASTER,
        Style::Line(2),
    ));
    let mut panels = vec![input];
    if let Some(w) = s.wall {
        let mut p = Panel::new(
            format!("(b) Wall at y = {} m on the slaves", num(w.y)),
            TIME,
            "wall force along y (N)",
        );
        p.distinguish = true;
        for i in 1..=t.slaves {
            p.series.push(Series {
                label: slave_label("wall on slave ", i, t.slaves),
                points: pts(t, &format!("ps{i}_2"))
                    .into_iter()
                    .map(|(x, y)| (x, w.force(y)))
                    .collect(),
                color: slave_color(i),
                style: Style::Line(1),
            });
        }
        panels.push(p);
    }
    Some(Figure {
        stem: format!("{prefix}force_input"),
        title: format!("{label}: input forces (N)"),
        panels,
        columns: 2,
    })
}

/// The grant timeline, in the manner of TrueTime's schedule plot: one row per slave,
/// a bar from s_k to t_k while slave i's packet is in flight and a dot at s_k; below,
/// the delays T_k (drawn) and t_k − s_k (effective, after the in-order rule) against
/// MAD.
pub fn grant_figure(
    g: &[GrantRecord],
    slaves: usize,
    mad: Option<f64>,
    label: &str,
    prefix: &str,
) -> Figure {
    let n = g
        .iter()
        .filter_map(|r| r.slave_number())
        .max()
        .unwrap_or(0)
        .max(slaves);
    let mut top = Panel::new(
        "Granted slave at each sampling instant s_k (bar: packet in flight, s_k to t_k)",
        "s_k (s)",
        "granted slave",
    );
    let mut names = vec!["none".to_string()];
    names.extend((1..=n).map(|i| format!("slave {i}")));
    top.y_names = Some(names);
    let ungranted = g.iter().any(|r| r.slave_number().is_none());
    // The `none` row only when some instant had no grant.
    top.y_range = Some((if ungranted { -0.6 } else { 0.4 }, n as f64 + 0.6));
    let half = 0.3;
    // Markers shrink as instants crowd: a 1200 px axis holds a few hundred 8 px dots.
    let dot = match g.len() {
        0..=200 => 4,
        201..=1000 => 2,
        _ => 1,
    };
    for r in g {
        if let Some(i) = r.slave_number() {
            top.bars.push(Bar {
                rect: (
                    r.s_k(),
                    r.t_k().max(r.s_k()),
                    i as f64 - half,
                    i as f64 + half,
                ),
                color: slave_color(i),
            });
        }
    }
    for i in 1..=n {
        let points: Vec<(f64, f64)> = g
            .iter()
            .filter(|r| r.slave_number() == Some(i))
            .map(|r| (r.s_k(), i as f64))
            .collect();
        top.series.push(Series {
            label: None,
            points,
            color: slave_color(i),
            style: Style::Points(dot),
        });
    }
    let none: Vec<(f64, f64)> = g
        .iter()
        .filter(|r| r.slave_number().is_none())
        .map(|r| (r.s_k(), 0.0))
        .collect();
    if !none.is_empty() {
        top.series.push(Series::new(
            format!("no slave granted ({})", none.len()),
            none,
            DERIVED,
            Style::Points(dot),
        ));
    }
    // The staircase joining the grants reads as a schedule for a few hundred
    // instants; past that it is a grey block hiding the bars, so it is left out.
    if g.len() <= 300 {
        top.series.push(Series::new(
            "granted slave",
            g.iter()
                .map(|r| (r.s_k(), r.slave_number().map_or(0.0, |i| i as f64)))
                .collect(),
            RGBColor(150, 150, 150),
            Style::Step(1),
        ));
    }

    let ms = |v: f64| v * 1e3;
    let mut bottom = Panel::new(
        "Delays: T_k as drawn, effective t_k − s_k (in-order rule), and when sent",
        "s_k (s)",
        "delay (ms)",
    );
    bottom.series.push(Series::new(
        "T_k as drawn",
        g.iter().map(|r| (r.s_k(), ms(r.delay()))).collect(),
        RGBColor(31, 119, 180),
        Style::Line(2),
    ));
    // In real time the scheduler sends at the grant, ahead of t_k: sent − s_k is
    // then its own latency, and t_k − s_k what the receivers wait for.
    let sent: Vec<(f64, f64)> = g
        .iter()
        .filter_map(|r| r.sent().map(|a| (r.s_k(), ms(a - r.s_k()))))
        .collect();
    if !sent.is_empty() {
        bottom.series.push(Series::new(
            "sent − s_k",
            sent,
            RGBColor(44, 160, 44),
            Style::Points(dot.div_ceil(2)),
        ));
    }
    // Rings, so that an effective delay equal to T_k or to the sent time (the
    // usual case) stays visible around the other marks.
    bottom.series.push(Series::new(
        "t_k − s_k effective",
        g.iter().map(|r| (r.s_k(), ms(r.t_k() - r.s_k()))).collect(),
        RGBColor(255, 127, 14),
        Style::Rings(dot + 1),
    ));
    if let (Some(mad), Some(first), Some(last)) = (mad, g.first(), g.last()) {
        bottom.series.push(Series::new(
            "MAD",
            vec![(first.s_k(), ms(mad)), (last.s_k(), ms(mad))],
            MASTER,
            Style::Dashed(1),
        ));
    }
    let lo = 0.0f64.min(g.iter().map(|r| ms(r.delay())).fold(0.0, f64::min));
    let hi = g
        .iter()
        .flat_map(|r| {
            [
                ms(r.delay()),
                ms(r.t_k() - r.s_k()),
                r.sent().map_or(0.0, |a| ms(a - r.s_k())),
            ]
        })
        .chain(mad.map(ms))
        .fold(0.0, f64::max);
    if hi > lo {
        bottom.y_range = Some((lo, hi * 1.1));
    }

    Figure {
        columns: 1,
        stem: format!("{prefix}grants"),
        title: format!("{label}: grant timeline"),
        panels: vec![top, bottom],
    }
}

/// A human name for a metric of the jitter harness; unknown names pass through.
pub fn metric_title(metric: &str) -> String {
    match metric {
        "wake" => "wake-up latency (actual wake − deadline)".into(),
        "exec" => "cycle execution time".into(),
        "period" => "period (wake to wake)".into(),
        "lateness" => "send lateness (the send of s_k's deliveries − s_k)".into(),
        "delivery" => "delivery lateness (actual − intended t_k)".into(),
        "delay" => "effective delay (the step a delivery took effect at − its s_k)".into(),
        "transport" => "transport latency (publish → taken at once)".into(),
        "pickup" => "pickup latency (send → taken at the robot's next step)".into(),
        m => m.replace('_', " "),
    }
}

/// File-name-safe form of a metric name.
fn safe(metric: &str) -> String {
    metric
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn curve(h: &Hgrm) -> Vec<(f64, f64)> {
    // The 100 % row has no finite 1/(1 − p); HdrHistogram's plotter leaves it out too.
    h.rows
        .iter()
        .filter(|r| r.1 < 1.0)
        .map(|r| (r.1, r.0))
        .collect()
}

/// Colour of a process role: master black, slaves as everywhere, others distinct.
fn role_color(role: &str, k: usize) -> RGBColor {
    if role == "master" {
        MASTER
    } else if let Some(i) = role.strip_prefix("slave").and_then(|s| s.parse().ok()) {
        slave_color(i)
    } else if role == "scheduler" {
        RGBColor(214, 39, 40)
    } else {
        SLAVES[k % SLAVES.len()]
    }
}

/// One figure per metric: each process's percentile curve with the cyclictest
/// baseline overlaid, the OS's own wake-up floor measured in the same run, which is
/// what a loop's latency must be judged against.
pub fn latency_figures(l: &Latencies, label: &str, prefix: &str) -> Vec<Figure> {
    l.metrics()
        .into_iter()
        .map(|metric| {
            let mut p = Panel::new(
                format!("Percentile distribution of the {}", metric_title(metric)),
                "percentile (log scale of 1/(1 − p))",
                "latency (µs, log scale)",
            );
            p.x_scale = Scale::Percentile;
            // A log latency axis: a p50 of tens of µs and a tail of ms both read.
            p.y_scale = Scale::Log;
            for (k, h) in l
                .processes
                .iter()
                .filter(|h| h.metric == metric)
                .enumerate()
            {
                p.series.push(Series::new(
                    h.role.clone(),
                    curve(h),
                    role_color(&h.role, k),
                    Style::Line(2),
                ));
            }
            if let Some(b) = &l.baseline {
                p.series.push(Series::new(
                    "cyclictest (OS wake-up floor)",
                    curve(b),
                    RGBColor(110, 110, 110),
                    Style::Dashed(3),
                ));
            }
            Figure {
                columns: 1,
                stem: format!("{prefix}latency_{}", safe(metric)),
                title: format!("{label}: {}", metric_title(metric)),
                panels: vec![p],
            }
        })
        .collect()
}

/// The baseline alone, when there is a cyclictest file but no process histogram.
pub fn baseline_figure(b: &Hgrm, label: &str, prefix: &str) -> Figure {
    let mut p = Panel::new(
        "Percentile distribution of cyclictest's wake-up latency",
        "percentile (log scale of 1/(1 − p))",
        "latency (µs, log scale)",
    );
    p.x_scale = Scale::Percentile;
    p.y_scale = Scale::Log;
    p.series.push(Series::new(
        "cyclictest",
        curve(b),
        RGBColor(110, 110, 110),
        Style::Dashed(3),
    ));
    Figure {
        columns: 1,
        stem: format!("{prefix}latency_cyclictest"),
        title: format!("{label}: OS wake-up latency baseline"),
        panels: vec![p],
    }
}

/// Both runs' max_i max_j |e_ij| over time on a log scale, where convergence is a
/// straight fall and the settling threshold a line, so that RR and TOD (or any two
/// runs) compare at a glance.
pub fn compare_figure(a: &Run, b: &Run, labels: (&str, &str)) -> Option<Figure> {
    let (ta, tb) = (a.trace.as_ref()?, b.trace.as_ref()?);
    let mut p = Panel::new(
        "Largest position error over slaves and joints",
        TIME,
        "max_i max_j |e_ij| (rad, log scale)",
    );
    p.y_scale = Scale::Log;
    p.series.push(Series::new(
        labels.0,
        ta.series(MAX_ERROR).to_vec(),
        RGBColor(31, 119, 180),
        Style::Line(2),
    ));
    p.series.push(Series::new(
        labels.1,
        tb.series(MAX_ERROR).to_vec(),
        RGBColor(255, 127, 14),
        // Dashed over the first, solid run: where the two coincide both still show.
        Style::Dashed(2),
    ));
    // `null` (a non-finite number) reads as NaN, which draws no line.
    let threshold = [a, b]
        .iter()
        .filter_map(|r| r.run_summary().map(|s| s.summary.settling_threshold))
        .find(|th| th.is_finite());
    let end = |t: &Trace| t.series(MAX_ERROR).last().map_or(0.0, |p| p.0);
    if let Some(th) = threshold {
        p.series.push(Series::new(
            format!("settling threshold {th} rad"),
            vec![(0.0, th), (end(ta).max(end(tb)), th)],
            RGBColor(110, 110, 110),
            Style::Line(1),
        ));
    }
    Some(Figure {
        columns: 1,
        stem: "compare".into(),
        title: format!("Largest position error: {} against {}", labels.0, labels.1),
        panels: vec![p],
    })
}

/// The cost of real time: every e_i of the recorded run against its ideal-timing
/// replay (`teleop sim`), one panel per joint, slave i's colour for both, the ideal
/// dashed.
pub fn cost_of_real_time_figure(recorded: &Trace, ideal: &Trace, label: &str) -> Figure {
    let panels = (1..=recorded.dof)
        .map(|j| {
            let mut p = Panel::new(
                format!("Position errors, joint {j}: recorded and ideal timing"),
                TIME,
                format!("e_i{j} (rad)"),
            );
            for i in 1..=recorded.slaves {
                let name = format!("e{i}_{j}");
                p.series.push(Series::new(
                    format!("e_{i} recorded"),
                    pts(recorded, &name),
                    slave_color(i),
                    Style::Line(1),
                ));
                p.series.push(Series::new(
                    format!("e_{i} ideal timing"),
                    pts(ideal, &name),
                    slave_color(i),
                    Style::Dashed(1),
                ));
            }
            p
        })
        .collect();
    Figure {
        columns: 1,
        stem: "cost_of_real_time".into(),
        title: format!("{label}: the recorded run against its ideal-timing replay"),
        panels,
    }
}
