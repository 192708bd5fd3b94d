//! The station's data-flow graph: each service's ports (from the role table of
//! `station_msgs::roles`, plus its backend's), resolved against the station's own services.
//!
//! [`check`] is part of loading a station: every required subscription has a publisher, and a
//! command topic has exactly one writer. [`Graph::to_dot`] draws it.

use crate::{ArmBackendKind, CameraSource, HandBackendKind, Station};
use station_msgs::roles::{self, Port, Ports, Role, TopicId, TopicKind};
use std::fmt::Write as _;

/// A topic of this station: a fixed topic, or the frame topic of one camera.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TopicInstance {
    pub id: TopicId,
    /// The camera of a `CameraFrame` topic; `None` for every other topic.
    pub camera: Option<String>,
}

impl TopicInstance {
    fn fixed(id: TopicId) -> Self {
        Self { id, camera: None }
    }

    /// The iceoryx2 service name.
    pub fn name(&self) -> String {
        match &self.camera {
            Some(c) => format!("camera/{c}/frame/v1"),
            None => self.id.name().to_string(),
        }
    }
}

/// A process of the graph: a service of the station file, or the orchestrator.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphNode {
    pub name: String,
    pub role: Role,
    /// Index into `Station::services`; `None` for the orchestrator.
    pub service: Option<usize>,
    pub publishes: Vec<TopicInstance>,
    /// With `required`.
    pub subscribes: Vec<(TopicInstance, bool)>,
}

/// One writer-to-reader flow over one topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphEdge {
    pub from: usize,
    pub to: usize,
    pub topic: TopicInstance,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    pub nodes: Vec<GraphNode>,
    pub edges: Vec<GraphEdge>,
}

/// A graph problem at one service (index into `Station::services`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct GraphError {
    pub service: usize,
    pub message: String,
}

/// The ports of one service: its role's, its backend's or source's, camera frames resolved.
fn service_ports(station: &Station, i: usize) -> (Vec<TopicInstance>, Vec<(TopicInstance, bool)>) {
    let s = &station.services[i];
    let mut tables: Vec<Ports> = vec![roles::ports(s.role)];
    if s.arm
        .as_ref()
        .is_some_and(|a| a.backend == ArmBackendKind::Sim)
        && s.role == Role::Arm
    {
        tables.push(roles::ARM_SIM_BACKEND);
    }
    if s.arm
        .as_ref()
        .is_some_and(|a| a.backend == ArmBackendKind::Franka)
        && s.role == Role::Arm
    {
        tables.push(roles::ARM_FRANKA_BACKEND);
    }
    if s.hand
        .as_ref()
        .is_some_and(|h| h.backend == HandBackendKind::Sim)
        && s.role == Role::Hand
    {
        tables.push(roles::HAND_SIM_BACKEND);
    }
    if s.camera
        .as_ref()
        .is_some_and(|c| c.source == CameraSource::Sim)
        && s.role == Role::Camera
    {
        tables.push(roles::CAMERA_SIM_SOURCE);
    }
    // Without a hand in the scene the sim publishes no hand state.
    let no_hand = s.role == Role::Sim && station.scene.is_some_and(|sc| !sc.has_hand());
    let keep = |p: &&Port| {
        !(no_hand && matches!(p.topic, TopicId::SimHandState | TopicId::SimHandCommand))
    };

    let mut publishes = Vec::new();
    let mut subscribes = Vec::new();
    for t in &tables {
        for p in t.publishes.iter().filter(keep) {
            match (p.topic, &s.camera) {
                (TopicId::CameraFrame, Some(c)) => publishes.push(TopicInstance {
                    id: TopicId::CameraFrame,
                    camera: Some(c.name.clone()),
                }),
                (TopicId::CameraFrame, None) => {}
                (id, _) => publishes.push(TopicInstance::fixed(id)),
            }
        }
        for p in t.subscribes.iter().filter(keep) {
            if p.topic == TopicId::CameraFrame {
                // A reader of camera frames reads every camera of the station.
                for (_, c) in station.cameras() {
                    let topic = TopicInstance {
                        id: TopicId::CameraFrame,
                        camera: Some(c.name.clone()),
                    };
                    subscribes.push((topic, p.required));
                }
            } else {
                subscribes.push((TopicInstance::fixed(p.topic), p.required));
            }
        }
    }
    (publishes, subscribes)
}

impl Graph {
    /// The graph of a loaded station: its services in file order, then the orchestrator.
    pub fn of(station: &Station) -> Graph {
        let mut nodes: Vec<GraphNode> = (0..station.services.len())
            .map(|i| {
                let (publishes, subscribes) = service_ports(station, i);
                GraphNode {
                    name: station.services[i].name.clone(),
                    role: station.services[i].role,
                    service: Some(i),
                    publishes,
                    subscribes,
                }
            })
            .collect();
        let o = roles::ports(Role::Orchestrator);
        nodes.push(GraphNode {
            name: "orchestrator".into(),
            role: Role::Orchestrator,
            service: None,
            publishes: o
                .publishes
                .iter()
                .map(|p| TopicInstance::fixed(p.topic))
                .collect(),
            subscribes: o
                .subscribes
                .iter()
                .map(|p| (TopicInstance::fixed(p.topic), p.required))
                .collect(),
        });
        let mut edges = Vec::new();
        for (to, reader) in nodes.iter().enumerate() {
            for (topic, _) in &reader.subscribes {
                for (from, writer) in nodes.iter().enumerate() {
                    if from != to && writer.publishes.contains(topic) {
                        edges.push(GraphEdge {
                            from,
                            to,
                            topic: topic.clone(),
                        });
                    }
                }
            }
        }
        Graph { nodes, edges }
    }

    /// The writers of `topic`, as node indices.
    pub fn writers(&self, topic: &TopicInstance) -> Vec<usize> {
        (0..self.nodes.len())
            .filter(|&n| self.nodes[n].publishes.contains(topic))
            .collect()
    }

    /// One line a service: role, what it publishes and what it reads (with `?` on an optional
    /// read) and from whom.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        for node in &self.nodes {
            let _ = writeln!(out, "{} ({})", node.name, node.role.name());
            if node.role == Role::External {
                let _ = writeln!(out, "    ports not declared (role \"external\")");
            }
            for t in &node.publishes {
                let readers: Vec<&str> = self
                    .edges
                    .iter()
                    .filter(|e| e.from == self.index(&node.name) && e.topic == *t)
                    .map(|e| self.nodes[e.to].name.as_str())
                    .collect();
                let _ = writeln!(out, "    publishes  {:<28} -> {}", t.name(), list(&readers));
            }
            for (t, required) in &node.subscribes {
                let writers: Vec<&str> = self
                    .writers(t)
                    .into_iter()
                    .map(|w| self.nodes[w].name.as_str())
                    .collect();
                let opt = if *required { " " } else { "?" };
                let _ = writeln!(
                    out,
                    "    reads{opt}     {:<28} <- {}",
                    t.name(),
                    list(&writers)
                );
            }
        }
        out
    }

    fn index(&self, name: &str) -> usize {
        self.nodes
            .iter()
            .position(|n| n.name == name)
            .unwrap_or(usize::MAX)
    }

    /// Graphviz DOT: services as boxes (by role), one arrow per flow labelled with its topic;
    /// command topics bold, optional reads dashed.
    pub fn to_dot(&self, title: &str) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "digraph station {{");
        let _ = writeln!(out, "    label=\"{title}\";");
        let _ = writeln!(out, "    rankdir=LR;");
        let _ = writeln!(out, "    node [shape=box, fontname=\"Helvetica\"];");
        let _ = writeln!(out, "    edge [fontname=\"Helvetica\", fontsize=10];");
        for (i, n) in self.nodes.iter().enumerate() {
            let style = match n.role {
                Role::Orchestrator => ", style=rounded",
                Role::External => ", style=dashed",
                _ => "",
            };
            let _ = writeln!(
                out,
                "    n{i} [label=\"{}\\n({})\"{style}];",
                n.name,
                n.role.name()
            );
        }
        for e in &self.edges {
            let required = self.nodes[e.to]
                .subscribes
                .iter()
                .any(|(t, r)| *t == e.topic && *r);
            let mut attrs = format!("label=\"{}\"", e.topic.name());
            if e.topic.id.kind() == TopicKind::Command {
                attrs.push_str(", style=bold");
            } else if !required {
                attrs.push_str(", style=dashed");
            }
            let _ = writeln!(out, "    n{} -> n{} [{attrs}];", e.from, e.to);
        }
        let _ = writeln!(out, "}}");
        out
    }
}

fn list(names: &[&str]) -> String {
    if names.is_empty() {
        "(nobody)".into()
    } else {
        names.join(", ")
    }
}

/// Every required subscription has a publisher; a command topic exactly one writer, any other
/// topic at most one service writing it. The first problem, at the service it is about.
pub(crate) fn check(station: &Station) -> Result<(), GraphError> {
    let graph = Graph::of(station);
    for node in &graph.nodes {
        let Some(i) = node.service else { continue };
        for t in &node.publishes {
            let writers = graph.writers(t);
            if let [first, second, ..] = writers[..]
                && graph.nodes[second].service == Some(i)
            {
                let kind = match t.id.kind() {
                    TopicKind::Command => "a command topic has exactly one writer",
                    _ => "a topic has one writing service in a station",
                };
                return Err(GraphError {
                    service: i,
                    message: format!(
                        "role `{}` publishes {}, which service `{}` already writes: {kind}",
                        node.role.name(),
                        t.name(),
                        graph.nodes[first].name
                    ),
                });
            }
        }
    }
    for node in &graph.nodes {
        let Some(i) = node.service else { continue };
        let camera_reader = node
            .subscribes
            .iter()
            .any(|(t, _)| t.id == TopicId::CameraFrame);
        let wants_cameras = roles::ports(node.role)
            .subscribes
            .iter()
            .any(|p| p.topic == TopicId::CameraFrame && p.required);
        if wants_cameras && !camera_reader {
            return Err(GraphError {
                service: i,
                message: format!(
                    "role `{}` reads camera frames, and this station has no camera service",
                    node.role.name()
                ),
            });
        }
        for (t, required) in &node.subscribes {
            if *required && graph.writers(t).is_empty() {
                let who = Role::SERVICE_ROLES
                    .into_iter()
                    .filter(|&r| roles::ports(r).publishes.iter().any(|p| p.topic == t.id))
                    .map(|r| format!("`{}`", r.name()))
                    .collect::<Vec<_>>()
                    .join(" or ");
                let hint = if who.is_empty() {
                    String::new()
                } else {
                    format!(" (a service of role {who} would)")
                };
                return Err(GraphError {
                    service: i,
                    message: format!(
                        "role `{}` reads {}, which no service of this station publishes{hint}",
                        node.role.name(),
                        t.name()
                    ),
                });
            }
        }
    }
    Ok(())
}
