//! The ports each role of a run opens, over iceoryx2 or UDP.

use super::iox::{
    ServiceNames, cleanup_dead_nodes, live_node, node, node_name, publisher, reader, run_qos,
    subscriber, telemetry_qos,
};
use super::{PortError, Pub, Sub, Transport, TransportError, udp, wake_service};
use crate::wire::{ControlMsg, DeliveryMsg, ReportMsg, SampleMsg, StatusMsg, TelemetryMsg};
use iceoryx2::prelude::*;
use teleop_common::RobotId;

fn udp_pub<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    ports: Vec<u16>,
) -> Result<Pub<T>, TransportError> {
    udp::UdpPub::new(ports)
        .map(Pub::Udp)
        .map_err(|e| TransportError::Port {
            name: "udp".into(),
            source: PortError::Udp(e),
        })
}

fn udp_sub<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    port: u16,
) -> Result<Sub<T>, TransportError> {
    udp::UdpSub::bind(port)
        .map(Sub::Udp)
        .map_err(|e| TransportError::Port {
            name: format!("udp 127.0.0.1:{port}"),
            source: PortError::Udp(e),
        })
}

/// The scheduler's ports.
pub struct SchedulerPorts {
    /// Keeps the iceoryx2 node alive.
    pub iox_node: Node<ipc::Service>,
    /// Robots' samples.
    pub samples: Sub<SampleMsg>,
    /// Robots' status.
    pub status: Sub<StatusMsg>,
    /// Deliveries to the master.
    pub deliver_master: Pub<DeliveryMsg>,
    /// Deliveries to the slaves.
    pub deliver_slaves: Pub<DeliveryMsg>,
    /// Run control.
    pub control: Pub<ControlMsg>,
    /// The robots' seconds (real time; over iceoryx2 whatever the transport).
    pub reports: Option<Sub<ReportMsg>>,
    /// The run's seconds, for the live view (real time; over iceoryx2 whatever the
    /// transport).
    pub telemetry: Option<Pub<TelemetryMsg>>,
}

impl SchedulerPorts {
    /// Opens the live view's services (real time): the robots' reports in, the
    /// telemetry out. Always over iceoryx2 on this host, UDP runs included: the
    /// live view is a local reader's, and the samples' transport stays the one under
    /// test.
    pub fn open_live(&mut self, prefix: &str, slaves: usize) -> Result<(), TransportError> {
        let names = ServiceNames::new(prefix)?;
        let q = run_qos(slaves);
        self.reports = Some(subscriber(
            &self.iox_node,
            names.name("reports"),
            q.reports,
        )?);
        self.telemetry = Some(publisher(
            &self.iox_node,
            names.name("telemetry"),
            q.telemetry,
            None,
        )?);
        Ok(())
    }

    /// Opens (or creates) the run's services as the scheduler.
    pub fn open(prefix: &str, slaves: usize, transport: Transport) -> Result<Self, TransportError> {
        let names = ServiceNames::new(prefix)?;
        let iox_node = node(&node_name(prefix, "scheduler"))?;
        // A live session owns its prefix: a second scheduler would take its ports.
        // Checked with our own node up, so two started at once both see the other.
        owns_role(prefix, "scheduler", &iox_node)?;
        if transport == Transport::Udp {
            let plan = udp::PortPlan::new(prefix, slaves);
            return Ok(SchedulerPorts {
                samples: udp_sub(plan.samples())?,
                status: udp_sub(plan.status())?,
                deliver_master: udp_pub(vec![plan.deliver_master()])?,
                deliver_slaves: udp_pub(plan.all_slave_deliveries())?,
                control: udp_pub(plan.all_controls())?,
                reports: None,
                telemetry: None,
                iox_node,
            });
        }
        let q = run_qos(slaves);
        let wake_name = wake_service(prefix);
        let wake = (transport == Transport::Iceoryx2Zenoh).then_some(wake_name.as_str());
        Ok(SchedulerPorts {
            samples: subscriber(&iox_node, names.name("samples"), q.samples)?,
            status: subscriber(&iox_node, names.name("status"), q.status)?,
            deliver_master: publisher(
                &iox_node,
                names.name("deliver-master"),
                q.deliver_master,
                wake,
            )?,
            deliver_slaves: publisher(
                &iox_node,
                names.name("deliver-slaves"),
                q.deliver_slaves,
                wake,
            )?,
            control: publisher(&iox_node, names.name("control"), q.control, wake)?,
            reports: None,
            telemetry: None,
            iox_node,
        })
    }
}

/// Refuses unless `own` is the only live iceoryx2 node of `role` on `prefix`, before
/// any port is created.
fn owns_role(prefix: &str, role: &str, own: &Node<ipc::Service>) -> Result<(), TransportError> {
    match live_node(&node_name(prefix, role), Some(own)) {
        Some(pid) => Err(TransportError::PrefixInUse {
            prefix: prefix.into(),
            role: role.into(),
            pid,
        }),
        None => Ok(()),
    }
}

/// What iceoryx2 would do as the node goes (see [`super::iox::config`]): clean what
/// processes killed meanwhile left.
impl Drop for SchedulerPorts {
    fn drop(&mut self) {
        cleanup_dead_nodes();
    }
}

impl Drop for RobotPorts {
    fn drop(&mut self) {
        cleanup_dead_nodes();
    }
}

/// A robot's ports (master or slave).
pub struct RobotPorts {
    /// Keeps the iceoryx2 node alive.
    pub iox_node: Node<ipc::Service>,
    /// Our samples to the scheduler.
    pub samples: Pub<SampleMsg>,
    /// Our status to the scheduler.
    pub status: Pub<StatusMsg>,
    /// Deliveries for us.
    pub deliveries: Sub<DeliveryMsg>,
    /// Run control.
    pub control: Sub<ControlMsg>,
    /// Our seconds to the scheduler (real time; over iceoryx2 whatever the
    /// transport, see [`SchedulerPorts::open_live`]).
    pub reports: Option<Pub<ReportMsg>>,
}

impl RobotPorts {
    /// Opens our end of the robots' reports (real time).
    pub fn open_reports(&mut self, prefix: &str, slaves: usize) -> Result<(), TransportError> {
        let names = ServiceNames::new(prefix)?;
        let q = run_qos(slaves);
        self.reports = Some(publisher(
            &self.iox_node,
            names.name("reports"),
            q.reports,
            None,
        )?);
        Ok(())
    }

    /// Opens (or creates) the run's services as `robot`.
    pub fn open(
        prefix: &str,
        slaves: usize,
        robot: RobotId,
        transport: Transport,
    ) -> Result<Self, TransportError> {
        let names = ServiceNames::new(prefix)?;
        let role = robot.to_string();
        let iox_node = node(&node_name(prefix, &role))?;
        // One process per robot: a restart finds its predecessor's node dead and
        // joins; a robot of a second run on this prefix finds it alive and refuses.
        owns_role(prefix, &role, &iox_node)?;
        if transport == Transport::Udp {
            let plan = udp::PortPlan::new(prefix, slaves);
            let deliveries = match robot {
                RobotId::Master => plan.deliver_master(),
                RobotId::Slave(_) => plan.deliver_slave(robot.wire()),
            };
            return Ok(RobotPorts {
                samples: udp_pub(vec![plan.samples()])?,
                status: udp_pub(vec![plan.status()])?,
                deliveries: udp_sub(deliveries)?,
                control: udp_sub(plan.control(robot.wire()))?,
                reports: None,
                iox_node,
            });
        }
        let q = run_qos(slaves);
        let (deliveries, dq) = match robot {
            RobotId::Master => ("deliver-master", q.deliver_master),
            RobotId::Slave(_) => ("deliver-slaves", q.deliver_slaves),
        };
        let wake_name = wake_service(prefix);
        let wake = (transport == Transport::Iceoryx2Zenoh).then_some(wake_name.as_str());
        Ok(RobotPorts {
            samples: publisher(&iox_node, names.name("samples"), q.samples, wake)?,
            status: publisher(&iox_node, names.name("status"), q.status, wake)?,
            deliveries: subscriber(&iox_node, names.name(deliveries), dq)?,
            control: subscriber(&iox_node, names.name("control"), q.control)?,
            reports: None,
            iox_node,
        })
    }
}

/// A reader of a run's telemetry from outside the run (`teleop top`, the launcher's
/// status line): a node of its own, named `<prefix>-<role>-<pid>`, and a subscriber
/// of the existing service, never a creator of it.
pub struct TelemetryReader {
    sub: Sub<TelemetryMsg>,
    // Dropped after the port (fields drop in order).
    _node: Node<ipc::Service>,
}

impl TelemetryReader {
    /// Opens run `prefix`'s telemetry as `role`; `None` while no such service exists.
    pub fn open(prefix: &str, role: &str) -> Result<Option<Self>, TransportError> {
        let names = ServiceNames::new(prefix)?;
        let own = node(&node_name(
            prefix,
            &format!("{role}-{}", std::process::id()),
        ))?;
        Ok(reader(&own, &names.name("telemetry"), telemetry_qos())?
            .map(|sub| TelemetryReader { sub, _node: own }))
    }

    /// The newest second received since the last call, if any.
    pub fn latest(&self) -> Result<Option<TelemetryMsg>, TransportError> {
        let mut last = None;
        while let Some(m) = self.sub.try_recv()? {
            last = Some(m);
        }
        Ok(last)
    }
}
