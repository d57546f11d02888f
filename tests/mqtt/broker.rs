//! A real Mosquitto (Debian's `mosquitto`) for the broker tests: started on a free loopback
//! port with a generated config, plain or TLS with a test CA made by `openssl`, killed and
//! restarted at will, stopped on drop. Shared by the polecam and the moderator tests
//! (`#[path = …] mod broker;`).
#![allow(dead_code)]

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The mosquitto binary (Debian puts it in /usr/sbin, not on a user's PATH).
pub fn mosquitto_binary() -> PathBuf {
    for p in ["/usr/sbin/mosquitto", "/usr/bin/mosquitto", "/usr/local/sbin/mosquitto"] {
        if Path::new(p).is_file() {
            return p.into();
        }
    }
    panic!("mosquitto is not installed: scripts/setup.sh installs it (apt-get install mosquitto)");
}

/// The test PKI: a CA, a server certificate for 127.0.0.1, a client certificate.
pub struct TestPki {
    pub ca: PathBuf,
    pub server_cert: PathBuf,
    pub server_key: PathBuf,
    pub client_cert: PathBuf,
    pub client_key: PathBuf,
    /// A CA that signed nothing here (for the refusal test).
    pub other_ca: PathBuf,
}

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl").current_dir(dir).args(args).output().expect("openssl must be installed");
    assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

impl TestPki {
    /// EC P-256 keys (PKCS#8), X.509 v3 with the extensions rustls/webpki require.
    pub fn generate(dir: &Path) -> Self {
        let key = |name: &str| {
            openssl(dir, &["genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", name])
        };
        for (k, c, cn) in [("ca.key", "ca.pem", "polecam test CA"), ("other-ca.key", "other-ca.pem", "unrelated CA")] {
            key(k);
            openssl(
                dir,
                &[
                    "req",
                    "-x509",
                    "-new",
                    "-key",
                    k,
                    "-out",
                    c,
                    "-days",
                    "2",
                    "-subj",
                    &format!("/CN={cn}"),
                    "-addext",
                    "basicConstraints=critical,CA:TRUE",
                    "-addext",
                    "keyUsage=critical,keyCertSign,cRLSign",
                ],
            );
        }
        for (name, ext) in [("server", "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"), ("client", "extendedKeyUsage=clientAuth\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n")] {
            key(&format!("{name}.key"));
            openssl(dir, &["req", "-new", "-key", &format!("{name}.key"), "-out", &format!("{name}.csr"), "-subj", &format!("/CN={name}")]);
            std::fs::write(dir.join(format!("{name}.ext")), ext).unwrap();
            openssl(dir, &["x509", "-req", "-in", &format!("{name}.csr"), "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", &format!("{name}.pem"), "-days", "2", "-extfile", &format!("{name}.ext")]);
        }
        Self {
            ca: dir.join("ca.pem"),
            server_cert: dir.join("server.pem"),
            server_key: dir.join("server.key"),
            client_cert: dir.join("client.pem"),
            client_key: dir.join("client.key"),
            other_ca: dir.join("other-ca.pem"),
        }
    }
}

/// A running broker.
pub struct Broker {
    pub port: u16,
    config: PathBuf,
    log: PathBuf,
    child: Option<Child>,
}

impl Broker {
    /// Plain MQTT on 127.0.0.1:`port`, anonymous.
    pub fn plain(dir: &Path) -> Self {
        let port = free_port();
        Self::with_config(dir, port, &format!("listener {port} 127.0.0.1\nallow_anonymous true\n"))
    }

    /// TLS with the test PKI: the client must present a certificate from the CA and log in
    /// with `user`/`password` (a mosquitto_passwd file).
    pub fn tls(dir: &Path, pki: &TestPki, user: &str, password: &str) -> Self {
        let port = free_port();
        let passwd = dir.join("passwd");
        std::fs::write(&passwd, "").unwrap();
        let st = Command::new("mosquitto_passwd")
            .args(["-b"])
            .arg(&passwd)
            .args([user, password])
            .output()
            .expect("mosquitto_passwd (package mosquitto)");
        assert!(st.status.success(), "mosquitto_passwd: {}", String::from_utf8_lossy(&st.stderr));
        let conf = format!(
            "listener {port} 127.0.0.1\nallow_anonymous false\npassword_file {}\ncafile {}\ncertfile {}\nkeyfile {}\nrequire_certificate true\ntls_version tlsv1.2\n",
            passwd.display(),
            pki.ca.display(),
            pki.server_cert.display(),
            pki.server_key.display()
        );
        Self::with_config(dir, port, &conf)
    }

    fn with_config(dir: &Path, port: u16, listener: &str) -> Self {
        let config = dir.join(format!("mosquitto-{port}.conf"));
        // Started as root, mosquitto drops to user "mosquitto", who cannot read the test's
        // private temporary folder: stay root then (the option has no effect otherwise).
        let is_root = Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
            .unwrap_or(false);
        let listener = if is_root { format!("user root\n{listener}") } else { listener.to_string() };
        let log = dir.join(format!("mosquitto-{port}.log"));
        std::fs::write(&config, format!("{listener}persistence false\nset_tcp_nodelay true\nlog_dest file {}\nlog_type error\nlog_type warning\nlog_type notice\nmax_queued_messages 10000\n", log.display())).unwrap();
        let mut b = Self { port, config, log, child: None };
        b.start();
        b
    }

    /// (Re)starts the broker on the same port and waits until it accepts connections.
    pub fn start(&mut self) {
        assert!(self.child.is_none(), "broker already running");
        let child = Command::new(mosquitto_binary())
            .arg("-c")
            .arg(&self.config)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start mosquitto");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            if let Some(st) = self.child.as_mut().unwrap().try_wait().unwrap() {
                panic!("mosquitto exited ({st}): {}", self.log_text());
            }
            assert!(
                Instant::now() < deadline,
                "mosquitto did not listen on {} within 10 s: {}",
                self.port,
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Kills the broker (SIGKILL: no orderly goodbye to the clients).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The independent subscriber (tests/mqtt/subscriber.py, paho-mqtt + asn1tools), running.
pub struct Subscriber {
    child: Child,
    pub out: PathBuf,
}

impl Subscriber {
    /// Subscribes to `filters` for at most `seconds`; waits until its subscriptions stand.
    pub fn start(
        repo: &Path,
        asn1: &Path,
        port: u16,
        filters: &[&str],
        seconds: f64,
        out: PathBuf,
        extra: &[&str],
    ) -> Self {
        assert!(!out.exists(), "{} exists already", out.display());
        let mut cmd = Command::new("python3");
        cmd.arg(repo.join("tests/mqtt/subscriber.py"))
            .args(["--port", &port.to_string(), "--seconds", &seconds.to_string(), "--out"])
            .arg(&out)
            .arg("--asn1")
            .arg(asn1);
        for f in filters {
            cmd.args(["--filter", f]);
        }
        let child = cmd
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 with paho-mqtt (scripts/setup.sh)");
        let mut s = Self { child, out };
        // (The caller gives each subscriber its own file: an old one's "ready" must not count.)
        let deadline = Instant::now() + Duration::from_secs(30);
        while !s.lines().iter().any(|l| l["ready"] == true) {
            if let Some(st) = s.child.try_wait().unwrap() {
                let mut err = String::new();
                use std::io::Read;
                let _ = s.child.stderr.take().unwrap().read_to_string(&mut err);
                panic!("subscriber exited ({st}): {err}");
            }
            assert!(Instant::now() < deadline, "subscriber not ready within 30 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        s
    }

    /// What it received so far (one JSON value per line).
    pub fn lines(&self) -> Vec<serde_json::Value> {
        std::fs::read_to_string(&self.out)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Stops it (SIGTERM, it writes what it has) and returns everything it received.
    pub fn finish(mut self) -> Vec<serde_json::Value> {
        unsafe { libc_kill(self.child.id() as i32, 15) };
        let _ = self.child.wait();
        self.lines()
    }
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}
