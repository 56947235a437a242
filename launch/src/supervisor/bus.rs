//! The launcher's own ports on the run's iceoryx2 services: the control channels of the
//! modules (`ckbot/ctl/<id>`), the wires (`ckbot/can<N>/ctl`) and the world, and the CAN
//! segments, where the launcher speaks as the user's PC (the dissertation's ZigBee bridge).
//! One publisher per service it has spoken on, on one node, all opened on first use.

use std::collections::{BTreeMap, BTreeSet};

use bus::catalog::Message;
use bus::{Body, Origin, ProcessName};
use shell::transport::{self, Sender, Shape};

pub(super) struct LauncherBus {
    prefix: String,
    node: Option<transport::IpcNode>,
    senders: BTreeMap<String, Sender>,
    /// The CAN segments' services among them (woken per batch, not per frame).
    can: BTreeSet<String>,
    /// Control samples sent since a request began, for its answer (the tool waits for their
    /// acknowledgements on the run's ack channel).
    pub(super) sent: Vec<crate::requests::SentControl>,
}

impl LauncherBus {
    /// Ports of the run whose services start with `prefix`; nothing is opened yet.
    pub(super) fn new(prefix: &str) -> Self {
        LauncherBus {
            prefix: prefix.to_string(),
            node: None,
            senders: BTreeMap::new(),
            can: BTreeSet::new(),
            sent: Vec::new(),
        }
    }

    fn sender(&mut self, service: &str, shape: Shape) -> anyhow::Result<&mut Sender> {
        if self.node.is_none() {
            self.node = Some(transport::create_node(&self.prefix, "launcher")?);
        }
        if !self.senders.contains_key(service) {
            let node = self.node.as_ref().expect("created above");
            let tx = Sender::open(node, service, shape, Origin::Launcher)?;
            self.senders.insert(service.to_string(), tx);
        }
        Ok(self.senders.get_mut(service).expect("opened above"))
    }

    /// Publishes control `body` for process `to` on `service`, wakes its receiver and notes
    /// the sample's sequence number (what `to` acknowledges).
    fn send(
        &mut self,
        to: ProcessName,
        service: &str,
        now_us: u64,
        body: Body,
    ) -> anyhow::Result<()> {
        // A module's control channel has the launcher alone as sender (every tool asks the
        // launcher); a wire's and the world's take many (modules register their filters).
        let shape = match to {
            ProcessName::Module(_) => Shape::OneToOne,
            _ => Shape::ManyToOne,
        };
        let tx = self.sender(service, shape)?;
        let seq = tx.publish(now_us, body)?;
        tx.notify()?;
        self.sent.push(crate::requests::SentControl { to, seq });
        Ok(())
    }

    /// A fault for one module over its control channel `ckbot/ctl/<segment>/<id>`.
    pub(super) fn module_ctl(
        &mut self,
        module: bus::ModuleAddr,
        now_us: u64,
        body: Body,
    ) -> anyhow::Result<()> {
        self.send(
            ProcessName::Module(module),
            &transport::module_ctl(module),
            now_us,
            body,
        )
    }

    /// A command for a segment's wire over `ckbot/can<N>/ctl` (cut, heal).
    pub(super) fn wire_ctl(&mut self, segment: u8, now_us: u64, body: Body) -> anyhow::Result<()> {
        self.send(
            ProcessName::Wire(segment),
            &transport::wire_ctl(segment),
            now_us,
            body,
        )
    }

    /// A partition or its heal for host `host`'s bridge over `ckbot/bridge/<host>/ctl` (on
    /// host 0; the bridges carry it there, as control crosses a partition).
    pub(super) fn bridge_ctl(&mut self, host: u8, now_us: u64, body: Body) -> anyhow::Result<()> {
        self.send(
            ProcessName::Bridge(host),
            &transport::bridge_ctl(host),
            now_us,
            body,
        )
    }

    /// The user's hand on the world: board commands, the jammer, reconfigurations, faults,
    /// the kick and the self-reassembly floor's faults.
    pub(super) fn world_ctl(&mut self, now_us: u64, body: Body) -> anyhow::Result<()> {
        self.send(ProcessName::World, &transport::world_ctl(), now_us, body)
    }

    /// A frame on CAN segment `segment`, published without a wake-up: the wire is woken once
    /// per batch ([`LauncherBus::notify_can`]).
    pub(super) fn can(&mut self, segment: u8, now_us: u64, msg: Message) -> anyhow::Result<()> {
        let service = transport::can_tx(segment);
        self.can.insert(service.clone());
        self.sender(&service, Shape::ManyToOne)?
            .publish(now_us, Body::Can(msg.to_frame()))?;
        Ok(())
    }

    /// Wakes the wires of every segment the launcher has published CAN frames on.
    pub(super) fn notify_can(&self) -> anyhow::Result<()> {
        for tx in self.can.iter().filter_map(|s| self.senders.get(s)) {
            tx.notify()?;
        }
        Ok(())
    }

    /// Closes every port and the node (the run is stopping); a later send opens them again.
    pub(super) fn close(&mut self) {
        self.senders.clear();
        self.can.clear();
        self.node = None;
    }
}

/// A cut as the four samples of the wire's control channel (one window of node ids each; the
/// wire applies the cut on the last).
pub fn cut_bodies(cut: &bus::wire::Cut) -> Vec<Body> {
    let (a, b) = cut.masks();
    (0..bus::wire::NodeMask::WINDOWS)
        .map(|w| Body::CutWindow {
            window: w as u8,
            a: a.0[w],
            b: b.0[w],
        })
        .collect()
}
