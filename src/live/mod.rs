//! The live view: each frame's results served over Foxglove's WebSocket protocol, by
//! Foxglove's own SDK, while the stream runs (`radarmoseve view`).
//!
//! Publishing never waits for a viewer. A channel's `log` hands each subscribed client a
//! copy of the message in that client's own queue of `QUEUE_FRAMES` frames' messages; a
//! client that reads slower loses its oldest messages there, and one that stops reading
//! holds that many frames, no more. The SDK does not tell the caller when it drops, so
//! every status message carries the count of frames published: a client sees the frames
//! it lost as the gaps in that count.

mod messages;

pub use messages::{LiveFrame, Predicted, Status};

use anyhow::{Context as _, Result};
use foxglove::schemas::{PointCloud, SceneUpdate};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    Channel, ChannelBuilder, Context, McapWriter, McapWriterHandle, PartialMetadata, RawChannel, Schema,
    WebSocketServer, WebSocketServerHandle,
};
use std::fs::File;
use std::io::BufWriter;
use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// Foxglove's default address, which the app offers first.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// The channels, by topic.
pub const POINTS_TOPIC: &str = "/radarmoseve/points";
pub const OBJECTS_TOPIC: &str = "/radarmoseve/objects";
pub const EGO_TOPIC: &str = "/radarmoseve/ego_velocity";
pub const STATUS_TOPIC: &str = "/radarmoseve/status";

/// Frames a client's queue holds before its oldest messages go (each frame is one message
/// on each of the four channels): what a stalled client costs in memory, and how far
/// behind a slow one may fall before it loses frames.
pub const QUEUE_FRAMES: usize = 8;
const CHANNELS: usize = 4;

/// A running server and its channels, in a context of their own (so that two servers in
/// one process never share messages).
pub struct Server {
    handle: Option<WebSocketServerHandle>,
    address: SocketAddr,
    points: Channel<PointCloud>,
    objects: Channel<SceneUpdate>,
    ego: Arc<RawChannel>,
    status: Arc<RawChannel>,
    watchers: Arc<Watchers>,
    recording: Option<McapWriterHandle<BufWriter<File>>>,
    /// The server and the channels hold it weakly: it lives as long as the server.
    context: Arc<Context>,
}

/// Counts the clients subscribed to the status channel: the viewers `--wait-clients`
/// waits for.
#[derive(Default)]
struct Watchers(AtomicUsize);

impl ServerListener for Watchers {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == STATUS_TOPIC {
            self.0.fetch_add(1, Ordering::SeqCst);
        }
    }

    /// Also called for each subscription of a client that disconnects.
    fn on_unsubscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == STATUS_TOPIC {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// `HOST:PORT` as one address to listen on, or an error that names the text and the cause.
pub fn parse_address(text: &str) -> Result<SocketAddr> {
    let mut found = text.to_socket_addrs().with_context(|| {
        format!("--listen {text:?}: not an address to listen on (HOST:PORT, such as {DEFAULT_ADDRESS})")
    })?;
    found.next().with_context(|| format!("--listen {text:?}: the host has no address"))
}

impl Server {
    /// Listens on `address` (port 0: any free one) and advertises the channels. A port in
    /// use, or an address this machine does not have, is an error that says so; the
    /// caller starts it before any other work.
    pub fn start(address: SocketAddr, name: &str) -> Result<Server> {
        // The SDK's bind error is a bare "address in use" from its runtime: try the address
        // first, so that the error names it and the cause.
        drop(TcpListener::bind(address).map_err(|e| match e.kind() {
            std::io::ErrorKind::AddrInUse => anyhow::anyhow!(
                "--listen {address}: the port is in use (another server, or another view); choose another \
                 with --listen HOST:PORT, or port 0 for any free one"
            ),
            std::io::ErrorKind::AddrNotAvailable => {
                anyhow::anyhow!("--listen {address}: this machine has no address {}", address.ip())
            }
            _ => anyhow::anyhow!("--listen {address}: cannot listen there: {e}"),
        })?);
        if address.ip().is_unspecified() {
            eprintln!("note: --listen {address} serves every network interface of this machine, not only this one");
        }
        let ctx = Context::new();
        let watchers = Arc::new(Watchers::default());
        let handle = WebSocketServer::new()
            .name(name)
            .listener(watchers.clone())
            .bind(address.ip().to_string(), address.port())
            .context(&ctx)
            .message_backlog_size(QUEUE_FRAMES * CHANNELS)
            .start_blocking()
            .with_context(|| format!("--listen {address}: the live view's server did not start"))?;
        let address = SocketAddr::new(address.ip(), handle.port());
        let json = |topic: &str, schema_name: &str, schema: &str| {
            ChannelBuilder::new(topic)
                .context(&ctx)
                .message_encoding("json")
                .schema(Schema::new(schema_name, "jsonschema", schema.as_bytes().to_vec()))
                .build_raw()
                .with_context(|| format!("cannot advertise {topic}"))
        };
        let ego = json(EGO_TOPIC, "radarmoseve.EgoVelocity", messages::EGO_SCHEMA)?;
        let status = json(STATUS_TOPIC, "radarmoseve.Status", messages::STATUS_SCHEMA)?;
        let points = ChannelBuilder::new(POINTS_TOPIC).context(&ctx).build::<PointCloud>();
        let objects = ChannelBuilder::new(OBJECTS_TOPIC).context(&ctx).build::<SceneUpdate>();
        Ok(Server {
            handle: Some(handle),
            address,
            points,
            objects,
            ego,
            status,
            watchers,
            recording: None,
            context: ctx,
        })
    }

    /// Where it listens (the port chosen where 0 was asked for).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// The clients subscribed to the status channel.
    pub fn watchers(&self) -> usize {
        self.watchers.0.load(Ordering::SeqCst)
    }

    /// From now on, every message also goes into a new MCAP file at `path` (Foxglove's
    /// schemas, as served), until `finish_recording`.
    pub fn record(&mut self, path: &Path) -> Result<()> {
        let writer = McapWriter::new()
            .context(&self.context)
            .create_new_buffered_file(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        self.recording = Some(writer);
        Ok(())
    }

    /// Writes the recording's indexes and summary and closes it.
    pub fn finish_recording(&mut self) -> Result<()> {
        if let Some(w) = self.recording.take() {
            w.close().context("cannot finish the MCAP recording")?;
        }
        Ok(())
    }

    /// One frame on every channel: the points, objects and ego velocity where it was
    /// predicted, and the status always, each stamped with the frame's time.
    pub fn publish(&self, frame: &LiveFrame, status: &Status) -> Result<()> {
        let at = PartialMetadata { log_time: Some(frame.stamp_ns.max(0) as u64) };
        if let Some(p) = &frame.predicted {
            self.points.log_with_meta(&messages::point_cloud(frame, p), at);
            self.objects.log_with_meta(&messages::scene(frame, p), at);
            self.ego.log_with_meta(&serde_json::to_vec(&messages::ego(frame, p))?, at);
        }
        self.status.log_with_meta(&serde_json::to_vec(status)?, at);
        Ok(())
    }
}

impl Drop for Server {
    /// Closes every connection, stops listening, and waits until the server's tasks end.
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_in_the_docs_shows_the_topics_served() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../docs/foxglove-layout.json")).expect("the layout is JSON");
        let panels = &layout["configById"];
        let three_d = &panels["3D!radarmoseve"]["topics"];
        assert!(three_d[POINTS_TOPIC]["visible"] == true && three_d[OBJECTS_TOPIC]["visible"] == true);
        let plotted: Vec<&str> =
            panels["Plot!egospeed"]["paths"].as_array().unwrap().iter().map(|p| p["value"].as_str().unwrap()).collect();
        assert!(plotted.contains(&format!("{EGO_TOPIC}.speed").as_str()));
        assert!(plotted.contains(&format!("{EGO_TOPIC}.sigma").as_str()));
        assert_eq!(panels["RawMessages!status"]["topicPath"], STATUS_TOPIC);
        // The three panels are the ones the layout places.
        let placed = layout["layout"].to_string();
        for id in ["3D!radarmoseve", "Plot!egospeed", "RawMessages!status"] {
            assert!(placed.contains(id), "{id} is not placed");
        }
    }

    #[test]
    fn an_address_is_host_and_port() {
        assert_eq!(parse_address("127.0.0.1:0").unwrap().port(), 0);
        assert!(parse_address("localhost:8765").is_ok());
        for bad in ["8765", "127.0.0.1", "127.0.0.1:70000", ""] {
            let e = parse_address(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("{bad:?}")), "{e}");
        }
    }
}
