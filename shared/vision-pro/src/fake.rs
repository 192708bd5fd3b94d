//! A fake Tracking Streamer app, the test peer: a gRPC server from the same `.proto` that streams
//! a script of updates to every client at a fixed rate, with hooks for what goes wrong with the
//! real one (a broken message, a frozen hand, a pause, a dropped connection); and a synthetic
//! ARKit hand skeleton to script a reach and grasp with.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use tokio::sync::{mpsc, oneshot};
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status};

use crate::proto::hand_tracking_service_server::{HandTrackingService, HandTrackingServiceServer};
use crate::proto::{Hand, HandUpdate, Matrix4x4, Skeleton};

/// What the fake streams, one update per tick.
pub enum Script {
    /// Played in order, from the start again after the last.
    Loop(Vec<HandUpdate>),
    /// Called with the tick number (0, 1, ...).
    Generate(Box<dyn FnMut(u64) -> HandUpdate + Send>),
}

impl Script {
    fn next(&mut self, tick: u64) -> HandUpdate {
        match self {
            Script::Loop(frames) if frames.is_empty() => HandUpdate::default(),
            Script::Loop(frames) => frames[(tick % frames.len() as u64) as usize].clone(),
            Script::Generate(f) => f(tick),
        }
    }
}

#[derive(Default)]
struct Control {
    inject: VecDeque<HandUpdate>,
    frozen: bool,
    paused: bool,
    clients: Vec<mpsc::Sender<Result<HandUpdate, Status>>>,
    requests: Vec<HandUpdate>,
    sent: u64,
}

struct Service {
    control: Arc<Mutex<Control>>,
}

#[tonic::async_trait]
impl HandTrackingService for Service {
    type StreamHandUpdatesStream = ReceiverStream<Result<HandUpdate, Status>>;

    async fn stream_hand_updates(
        &self,
        request: Request<HandUpdate>,
    ) -> Result<Response<Self::StreamHandUpdatesStream>, Status> {
        let (tx, rx) = mpsc::channel(64);
        let mut c = self.control.lock().unwrap();
        c.requests.push(request.into_inner());
        c.clients.push(tx);
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// The fake app; dropping it (or [`FakeVisionPro::stop`]) closes the port and every connection.
pub struct FakeVisionPro {
    control: Arc<Mutex<Control>>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl FakeVisionPro {
    /// Binds `bind` (`"127.0.0.1:0"` for any free port) and streams `script` at `rate_hz` to every
    /// client. Returns the address it listens on.
    pub fn start(
        bind: &str,
        script: Script,
        rate_hz: f64,
    ) -> std::io::Result<(FakeVisionPro, SocketAddr)> {
        // Bound here, so the caller gets the port and a bind error at once.
        let listener = std::net::TcpListener::bind(bind)?;
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let control = Arc::new(Mutex::new(Control::default()));
        let (stop, stopped) = oneshot::channel();
        let c = control.clone();
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let thread = std::thread::Builder::new()
            .name("fake-vision-pro".into())
            .spawn(move || {
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap();
                rt.block_on(async move {
                    let listener = tokio::net::TcpListener::from_std(listener).unwrap();
                    let server = tonic::transport::Server::builder()
                        .add_service(HandTrackingServiceServer::new(Service {
                            control: c.clone(),
                        }))
                        .serve_with_incoming(TcpListenerStream::new(listener));
                    tokio::spawn(server);
                    tokio::spawn(produce(c, script, period));
                    let _ = stopped.await;
                });
                // Dropping the runtime drops the server's tasks: the listener and every connection close.
            })?;
        Ok((
            FakeVisionPro {
                control,
                stop: Some(stop),
                thread: Some(thread),
            },
            addr,
        ))
    }

    /// Sends `update` at the next tick instead of the script's (once), paused or not.
    pub fn inject(&self, update: HandUpdate) {
        self.control.lock().unwrap().inject.push_back(update);
    }

    /// While frozen, every tick resends the last script update bit for bit (the app does this
    /// when ARKit stops tracking a hand).
    pub fn freeze(&self, frozen: bool) {
        self.control.lock().unwrap().frozen = frozen;
    }

    /// While paused only injected updates are sent; connections stay open.
    pub fn pause(&self, paused: bool) {
        self.control.lock().unwrap().paused = paused;
    }

    /// Ends every open stream with an `UNAVAILABLE` status.
    pub fn drop_connections(&self) {
        let clients = std::mem::take(&mut self.control.lock().unwrap().clients);
        for c in clients {
            let _ = c.try_send(Err(Status::unavailable(
                "fake Vision Pro: connection dropped",
            )));
        }
    }

    /// Streams open now.
    pub fn clients(&self) -> usize {
        let mut c = self.control.lock().unwrap();
        c.clients.retain(|t| !t.is_closed());
        c.clients.len()
    }

    /// The requests clients opened their streams with, in order.
    pub fn requests(&self) -> Vec<HandUpdate> {
        self.control.lock().unwrap().requests.clone()
    }

    /// Updates sent (to every client at once counts one).
    pub fn sent(&self) -> u64 {
        self.control.lock().unwrap().sent
    }

    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FakeVisionPro {
    fn drop(&mut self) {
        self.shutdown();
    }
}

async fn produce(control: Arc<Mutex<Control>>, mut script: Script, period: Duration) {
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut tick = 0u64;
    let mut last: Option<HandUpdate> = None;
    loop {
        ticker.tick().await;
        let mut c = control.lock().unwrap();
        // Injected updates go out even while paused, so a test knows what was sent last.
        if c.paused && c.inject.is_empty() {
            continue;
        }
        let update = if let Some(u) = c.inject.pop_front() {
            u
        } else if let (true, Some(l)) = (c.frozen, &last) {
            l.clone()
        } else {
            let u = script.next(tick);
            tick += 1;
            last = Some(u.clone());
            u
        };
        // A client that cannot keep up loses updates, as a slow reader of the real app would.
        c.clients.retain(|t| !t.is_closed());
        for t in &c.clients {
            let _ = t.try_send(Ok(update.clone()));
        }
        c.sent += 1;
    }
}

/// The app's row-major matrix of a pose.
pub fn matrix_of(pose: &Isometry3<f64>) -> Matrix4x4 {
    let h = pose.to_homogeneous();
    let e = |r: usize, c: usize| h[(r, c)] as f32;
    Matrix4x4 {
        m00: e(0, 0),
        m01: e(0, 1),
        m02: e(0, 2),
        m03: e(0, 3),
        m10: e(1, 0),
        m11: e(1, 1),
        m12: e(1, 2),
        m13: e(1, 3),
        m20: e(2, 0),
        m21: e(2, 1),
        m22: e(2, 2),
        m23: e(2, 3),
        m30: 0.0,
        m31: 0.0,
        m32: 0.0,
        m33: 1.0,
    }
}

/// An update with the right hand (and optionally the left and the head).
pub fn update(
    right: Option<Hand>,
    left: Option<Hand>,
    head_yup: Option<Isometry3<f64>>,
) -> HandUpdate {
    HandUpdate {
        left_hand: left,
        right_hand: right,
        head: head_yup.as_ref().map(matrix_of),
    }
}

/// Bone lengths of an adult hand, metres: the knuckle (MCP) of each finger from the wrist along
/// the hand and across it (towards the thumb), then the proximal, middle and distal phalanges.
/// Roughly the 50th percentile of adult hand anthropometry (palm ~9 cm, middle finger ~9.7 cm).
const FINGERS: [(f64, f64, [f64; 3]); 4] = [
    (0.090, 0.024, [0.040, 0.024, 0.022]),  // index
    (0.092, 0.004, [0.045, 0.028, 0.024]),  // middle
    (0.086, -0.014, [0.042, 0.027, 0.024]), // ring
    (0.078, -0.031, [0.033, 0.019, 0.020]), // little
];
/// The thumb's CMC (the app's thumbKnuckle) from the wrist: along, across, towards the palm;
/// then its metacarpal, proximal and distal phalanges.
const THUMB_BASE: (f64, f64, f64) = (0.028, 0.024, 0.012);
const THUMB_BONES: [f64; 3] = [0.045, 0.032, 0.028];
/// Flexion at a full fist (0 open .. 1 fist), per joint from the knuckle out.
const FIST_FLEXION_RAD: [f64; 3] = [1.45, 1.75, 1.20];
const THUMB_FIST_FLEXION_RAD: [f64; 3] = [0.45, 0.60, 0.70];

/// A right hand as the app sends it: `wristMatrix` the hand anchor in ARKit's Y-up world, and 25
/// `jointMatrices` relative to it, in ARKit's right-hand axes (+x from the fingers towards the
/// forearm, +y out of the back of the hand, +z towards the thumb; each joint's +x along its bone,
/// pointing back towards the wrist). `curl` goes from 0 (open, flat) to 1 (a fist).
pub fn synthetic_hand(wrist_in_world_yup: Isometry3<f64>, curl: f64) -> Hand {
    synthetic_hand_posed(wrist_in_world_yup, FIST_FLEXION_RAD.map(|f| curl * f), curl)
}

/// [`synthetic_hand`] in another shape than open-to-fist: each of the four fingers flexed by
/// `finger_flexion_rad` at its knuckle, middle and end joints (a hook is a flexed knuckle with the
/// other two less so), the thumb at `thumb_curl` (0 open .. 1 as in a fist).
pub fn synthetic_hand_posed(
    wrist_in_world_yup: Isometry3<f64>,
    finger_flexion_rad: [f64; 3],
    thumb_curl: f64,
) -> Hand {
    // The hand's anatomical directions in the anchor's axes.
    let distal = -Vector3::x();
    let volar = -Vector3::y();
    let radial = Vector3::z();
    let at = |along: f64, across: f64, palmward: f64| {
        along * distal + across * radial + palmward * volar
    };

    let mut joints: Vec<Isometry3<f64>> = vec![Isometry3::identity()]; // the wrist: the anchor itself
    // Thumb: starts pointing along and across the hand, bends towards the palm and the little finger.
    let thumb_open = (0.55 * distal + 0.83 * radial).normalize();
    let thumb_in = (0.6 * volar - 0.8 * radial).normalize();
    let mut p = at(THUMB_BASE.0, THUMB_BASE.1, THUMB_BASE.2);
    let mut angle = 0.0;
    let mut dir = thumb_open;
    for (i, bone) in THUMB_BONES.iter().enumerate() {
        angle += thumb_curl * THUMB_FIST_FLEXION_RAD[i];
        dir = (angle.cos() * thumb_open + angle.sin() * thumb_in).normalize();
        joints.push(joint(p, dir));
        p += *bone * dir;
    }
    joints.push(joint(p, dir)); // the tip

    for (along, across, bones) in FINGERS {
        // The metacarpal joint sits near the wrist, a third of the way to the knuckle.
        let knuckle = at(along, across, 0.0);
        joints.push(joint(
            at(along * 0.3, across * 0.6, 0.0),
            (knuckle - at(along * 0.3, across * 0.6, 0.0)).normalize(),
        ));
        let mut p = knuckle;
        let mut angle = 0.0;
        let mut dir = distal;
        for (i, bone) in bones.iter().enumerate() {
            angle += finger_flexion_rad[i];
            // Flexion turns the bone from along the hand towards the palm.
            dir = angle.cos() * distal + angle.sin() * volar;
            joints.push(joint(p, dir));
            p += *bone * dir;
        }
        joints.push(joint(p, dir));
    }
    debug_assert_eq!(joints.len(), 25);
    Hand {
        wrist_matrix: Some(matrix_of(&wrist_in_world_yup)),
        skeleton: Some(Skeleton {
            joint_matrices: joints.iter().map(matrix_of).collect(),
        }),
    }
}

/// [`synthetic_hand`] with the newer app's two forearm joints appended (27 joints): forearmWrist
/// at the wrist, forearmArm 25 cm up the forearm.
pub fn synthetic_hand_with_forearm(wrist_in_world_yup: Isometry3<f64>, curl: f64) -> Hand {
    let mut hand = synthetic_hand(wrist_in_world_yup, curl);
    let joints = &mut hand.skeleton.as_mut().unwrap().joint_matrices;
    joints.push(matrix_of(&Isometry3::identity()));
    joints.push(matrix_of(&Isometry3::translation(0.25, 0.0, 0.0)));
    hand
}

/// A joint at `p` whose +x points back along `bone_dir` (ARKit's right hand), +y as near the back
/// of the hand as that allows.
fn joint(p: Vector3<f64>, bone_dir: Vector3<f64>) -> Isometry3<f64> {
    let x = -bone_dir.normalize();
    let dorsal = Vector3::y();
    let y_hint = if x.cross(&dorsal).norm() < 1e-6 {
        Vector3::z()
    } else {
        dorsal
    };
    let y = (y_hint - y_hint.dot(&x) * x).normalize();
    let z = x.cross(&y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}
