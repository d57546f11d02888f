//! A real three-node NATS cluster (Debian's `nats-server` 2.9) on loopback for the cluster
//! tests: each node with its client port, a cluster route to the other two, JetStream with its
//! own store directory (NATS keeps MQTT sessions and QoS 1 messages there) and an MQTT 3.1.1
//! listener; killed (SIGKILL) and restarted by index, stopped on drop.
#![allow(dead_code)]

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// The test that includes this module includes tests/mqtt/broker.rs as `broker` too.
use crate::broker::free_port;

pub fn nats_binary() -> PathBuf {
    for p in ["/usr/bin/nats-server", "/usr/sbin/nats-server", "/usr/local/bin/nats-server"] {
        if Path::new(p).is_file() {
            return p.into();
        }
    }
    panic!("nats-server is not installed: scripts/setup.sh installs it (apt-get install nats-server)");
}

pub struct Node {
    pub mqtt_port: u16,
    /// The monitoring port (`/jsz` says who leads JetStream's meta group).
    pub http_port: u16,
    config: PathBuf,
    log: PathBuf,
    child: Option<Child>,
}

pub struct Cluster {
    pub nodes: Vec<Node>,
}

impl Cluster {
    /// Three nodes, started, each accepting MQTT connections and routed to the others.
    pub fn start(dir: &Path) -> Self {
        let routes: Vec<u16> = (0..3).map(|_| free_port()).collect();
        let route_list = routes.iter().map(|p| format!("nats://127.0.0.1:{p}")).collect::<Vec<_>>().join(", ");
        let mut nodes = Vec::new();
        for (i, route) in routes.iter().enumerate() {
            let (client, mqtt_port, http_port) = (free_port(), free_port(), free_port());
            let store = dir.join(format!("js{i}"));
            let config = dir.join(format!("n{i}.conf"));
            std::fs::write(
                &config,
                format!(
                    "server_name: n{i}\nlisten: 127.0.0.1:{client}\nhttp: 127.0.0.1:{http_port}\njetstream {{ store_dir: \"{}\" }}\n\
                     cluster {{ name: polecam-test, listen: 127.0.0.1:{route}, routes: [{route_list}] }}\nmqtt {{ listen: 127.0.0.1:{mqtt_port} }}\n",
                    store.display()
                ),
            )
            .unwrap();
            nodes.push(Node { mqtt_port, http_port, config, log: dir.join(format!("n{i}.log")), child: None });
        }
        let mut c = Self { nodes };
        for i in 0..3 {
            c.spawn(i);
        }
        for i in 0..3 {
            c.wait_listening(i);
        }
        c
    }

    /// The index of the node leading JetStream's meta group, once the cluster has elected one
    /// (MQTT sessions live in JetStream: no node takes a CONNECT before there is a leader).
    pub fn meta_leader(&self, timeout: Duration) -> usize {
        let deadline = Instant::now() + timeout;
        loop {
            for n in &self.nodes {
                let url = format!("http://127.0.0.1:{}/jsz", n.http_port);
                if let Ok(r) = ureq::get(&url).call() {
                    let v: serde_json::Value = r.into_json().unwrap_or_default();
                    if let Some(name) = v["meta_cluster"]["leader"].as_str() {
                        if let Some(i) = name.strip_prefix('n').and_then(|i| i.parse().ok()) {
                            return i;
                        }
                    }
                }
            }
            assert!(Instant::now() < deadline, "no JetStream meta leader within {timeout:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn spawn(&mut self, i: usize) {
        let n = &mut self.nodes[i];
        assert!(n.child.is_none(), "node {i} already running");
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&n.log).unwrap();
        n.child = Some(
            Command::new(nats_binary())
                .arg("-c")
                .arg(&n.config)
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("start nats-server"),
        );
    }

    fn wait_listening(&mut self, i: usize) {
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect(("127.0.0.1", self.nodes[i].mqtt_port)).is_err() {
            if let Some(st) = self.nodes[i].child.as_mut().unwrap().try_wait().unwrap() {
                panic!("nats-server n{i} exited ({st}): {}", self.log_text(i));
            }
            assert!(Instant::now() < deadline, "n{i} did not listen for MQTT within 20 s: {}", self.log_text(i));
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILL: no goodbye to clients or routes.
    pub fn kill(&mut self, i: usize) {
        if let Some(mut c) = self.nodes[i].child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn restart(&mut self, i: usize) {
        self.spawn(i);
        self.wait_listening(i);
    }

    pub fn url(&self, i: usize) -> String {
        format!("mqtt://127.0.0.1:{}", self.nodes[i].mqtt_port)
    }

    pub fn log_text(&self, i: usize) -> String {
        std::fs::read_to_string(&self.nodes[i].log).unwrap_or_default()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for i in 0..self.nodes.len() {
            self.kill(i);
        }
    }
}
