//! The paper's figures with both protocols on one axis per joint: joint positions
//! (q_m and every q_si) and position errors e_i, joints side by side as the paper's
//! (a) and (b). Built from `teleop report`'s data and figure types, drawn by its
//! renderer.

use crate::report_cmd::data::Trace;
use crate::report_cmd::figure::{Figure, Panel, Series, protocol_look};

/// One protocol's run, as the figures name and draw it.
pub struct Curves<'a> {
    /// `RR`, `TOD`.
    pub name: String,
    /// Its trace.
    pub trace: &'a Trace,
}

/// One panel per joint with, for each protocol, the curves `column(i, j)` of every
/// slave i (1..=N) and optionally the master's `master(j)`.
fn per_joint(
    runs: &[Curves],
    title: &str,
    y_label: &str,
    slave: (&dyn Fn(usize, usize) -> String, &str),
    master: Option<(&dyn Fn(usize) -> String, &str)>,
) -> Vec<Panel> {
    let dof = runs.iter().map(|r| r.trace.dof).min().unwrap_or(0);
    (1..=dof)
        .map(|j| {
            let mut p = Panel::new(
                format!(
                    "{}{title} of joint {j}",
                    crate::report_cmd::figures::joint_letter(j)
                ),
                "t (s)",
                y_label.replace("{j}", &j.to_string()),
            );
            for (k, run) in runs.iter().enumerate() {
                let (color, style) = protocol_look(k, 1);
                for i in 1..=run.trace.slaves {
                    p.series.push(Series {
                        label: (i == 1).then(|| format!("{}: {}", run.name, slave.1)),
                        points: run.trace.series(&(slave.0)(i, j)).to_vec(),
                        color,
                        style,
                    });
                }
                if let Some((column, label)) = master {
                    let (color, style) = protocol_look(k, 3);
                    p.series.push(Series::new(
                        format!("{}: {label}", run.name),
                        run.trace.series(&column(j)).to_vec(),
                        color,
                        style,
                    ));
                }
            }
            p
        })
        .collect()
}

/// `positions` and `errors`, both protocols per joint; `what` names the runs (the
/// scenario, N, h) in the titles.
pub fn overlays(runs: &[Curves], what: &str) -> Vec<Figure> {
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    let against = names.join(" and ");
    let n = runs.first().map_or(0, |r| r.trace.slaves);
    let slaves = match n {
        0 | 1 => "slave q_si".to_string(),
        n => format!("slaves q_s1 … q_s{n} (thin)"),
    };
    let errors = match n {
        0 | 1 => "e_i".to_string(),
        n => format!("e_1 … e_{n}"),
    };
    vec![
        Figure {
            columns: 2,
            stem: "positions".into(),
            title: format!("{what}: joint positions under {against}"),
            panels: per_joint(
                runs,
                "Positions",
                "q_{j} (rad)",
                (&|i, j| format!("qs{i}_{j}"), &slaves),
                Some((&|j| format!("qm_{j}"), "master q_m (thick)")),
            ),
        },
        Figure {
            columns: 2,
            stem: "errors".into(),
            title: format!("{what}: position errors e_i = q_m − (q_si − γ_i) under {against}"),
            panels: per_joint(
                runs,
                "Errors",
                "e_i{j} (rad)",
                (&|i, j| format!("e{i}_{j}"), &errors),
                None,
            ),
        },
    ]
}
