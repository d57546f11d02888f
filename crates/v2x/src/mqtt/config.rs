//! `[mqtt]`, the same section on both units: the broker URL, identity, credentials and TLS,
//! the topic scheme's settings, the buffer; its checks and the client options it makes.

use super::*;

/// `[mqtt]`, the same section on both units.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttConfig {
    /// `mqtt://HOST[:PORT]` (1883) or `mqtts://HOST[:PORT]` (8883); absent = no broker. Several
    /// (a list, or comma-separated as `--mqtt` takes them): the nodes of one cluster, tried in
    /// order, the next one when the current one is lost.
    #[serde(deserialize_with = "one_or_many_urls")]
    pub url: Option<String>,
    /// Default: `<unit>-<station id>` (a broker drops an older session with the same id).
    pub client_id: Option<String>,
    pub username: Option<String>,
    /// A file holding the password (kept out of the config; the first line is used).
    pub password_file: Option<String>,
    /// PEM CA certificate(s) the broker's certificate must chain to (mqtts://).
    pub ca_file: Option<String>,
    /// PEM client certificate and its PKCS#8/SEC1/RSA key, for brokers that require them.
    pub client_cert: Option<String>,
    pub client_key: Option<String>,
    pub topic_prefix: String,
    pub tile_zoom: u8,
    /// Messages kept while the broker is away; the oldest is dropped when full.
    pub buffer_messages: usize,
    pub keep_alive_s: u64,
    /// polecam: also publish every CPM as JSON on `<prefix>/json/cpm/…`.
    pub json: bool,
    /// polecam: how often the retained health status is refreshed.
    pub health_every_s: f64,
    /// moderator: how far beyond the approach distance the subscribed tiles reach (a pole
    /// reports objects up to its cameras' range away from itself, ≈ 120 m).
    pub margin_m: f64,
    /// moderator: how often the retained state topic is refreshed.
    pub state_every_s: f64,
}

impl Default for MqttConfig {
    fn default() -> Self {
        Self {
            url: Default::default(),
            client_id: Default::default(),
            username: Default::default(),
            password_file: Default::default(),
            ca_file: Default::default(),
            client_cert: Default::default(),
            client_key: Default::default(),
            topic_prefix: "its/v1".into(),
            tile_zoom: tile::DEFAULT_ZOOM,
            buffer_messages: 1_024,
            keep_alive_s: 5,
            json: Default::default(),
            health_every_s: 5.0,
            margin_m: 150.0,
            state_every_s: 1.0,
        }
    }
}

/// A parsed broker URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BrokerUrl {
    pub tls: bool,
    pub host: String,
    pub port: u16,
}

impl std::fmt::Display for BrokerUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}://{}:{}", if self.tls { "mqtts" } else { "mqtt" }, self.host, self.port)
    }
}

/// `url = "mqtt://A"` or `url = ["mqtt://A", "mqtt://B"]`, kept as the comma-separated text
/// `--mqtt` takes.
fn one_or_many_urls<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Urls {
        One(String),
        Many(Vec<String>),
    }
    Ok(Some(match Urls::deserialize(d)? {
        Urls::One(u) => u,
        Urls::Many(v) => v.join(","),
    }))
}

/// One or more broker URLs, comma-separated (the nodes of one cluster); the error names the
/// one that is wrong.
pub fn parse_broker_urls(urls: &str) -> Result<Vec<BrokerUrl>, String> {
    let list: Vec<&str> = urls.split(',').map(str::trim).collect();
    let mut out = Vec::with_capacity(list.len());
    for (i, u) in list.iter().enumerate() {
        let b = parse_broker_url(u).map_err(|e| {
            if list.len() > 1 {
                format!("broker {} of {} ({u:?}): {e}", i + 1, list.len())
            } else {
                e
            }
        })?;
        if out.first().is_some_and(|f: &BrokerUrl| f.tls != b.tls) {
            return Err("mix of mqtt:// and mqtts:// brokers: one cluster, one transport".into());
        }
        out.push(b);
    }
    Ok(out)
}

/// `mqtt://HOST[:PORT]` or `mqtts://HOST[:PORT]`.
pub fn parse_broker_url(url: &str) -> Result<BrokerUrl, String> {
    let (tls, rest) = if let Some(r) = url.strip_prefix("mqtt://") {
        (false, r)
    } else if let Some(r) = url.strip_prefix("mqtts://") {
        (true, r)
    } else {
        return Err("must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT]".into());
    };
    let rest = rest.trim_end_matches('/');
    let (host, port) = match rest.rsplit_once(':') {
        Some((h, p)) if !h.ends_with(']') || h.starts_with('[') => {
            (h, p.parse::<u16>().map_err(|_| format!("port {p:?} is not a number 1..65535"))?)
        }
        _ => (rest, if tls { 8883 } else { 1883 }),
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || port == 0 {
        return Err("needs a host and a port above 0".into());
    }
    // A host name or an address, nothing else: "mqtt://A:1883,mqtt://B:1883" once parsed as
    // host "A:1883,mqtt://B" and failed only at connect time, ten times, silently.
    if let Some(c) = host.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_' | ':' | '%'))) {
        return Err(format!("host {host:?} has a {c:?}: one broker per URL (mqtt://HOST[:PORT])"));
    }
    if !host.contains('%') && host.contains(':') && host.parse::<std::net::Ipv6Addr>().is_err() {
        return Err(format!("host {host:?} is neither a name nor an address"));
    }
    Ok(BrokerUrl { tls, host: host.to_string(), port })
}

impl MqttConfig {
    /// Adds every problem of the section to `out`.
    pub fn validate(&self, out: &mut Problems) {
        if let Some(u) = &self.url {
            match parse_broker_urls(u).map(|v| v[0].clone()) {
                Err(why) => out.push("mqtt.url", format!("{u:?}"), why),
                Ok(b) if !b.tls && (self.ca_file.is_some() || self.client_cert.is_some()) => out.push(
                    "mqtt.url",
                    format!("{u:?}"),
                    "ca_file / client_cert are given but the URL is not mqtts://".to_string(),
                ),
                Ok(_) => {}
            }
        }
        if self.client_cert.is_some() != self.client_key.is_some() {
            out.push(
                "mqtt.client_key",
                format!("{:?}", self.client_key),
                "client_cert and client_key go together".to_string(),
            );
        }
        if self.password_file.is_some() && self.username.is_none() {
            out.push("mqtt.username", "absent", "a password needs a username (MQTT 3.1.1 §3.1.2.9)");
        }
        if self.topic_prefix.is_empty() || self.topic_prefix.contains(['+', '#']) || self.topic_prefix.ends_with('/') {
            out.push(
                "mqtt.topic_prefix",
                format!("{:?}", self.topic_prefix),
                "must be a topic without wildcards or a trailing '/'".to_string(),
            );
        }
        if !(1..=tile::MAX_ZOOM).contains(&self.tile_zoom) {
            out.push("mqtt.tile_zoom", self.tile_zoom.to_string(), format!("must be within 1..{}", tile::MAX_ZOOM));
        }
        if self.buffer_messages == 0 {
            out.push("mqtt.buffer_messages", 0, "must be at least 1");
        }
        // rumqttc refuses a keep-alive below 5 s.
        if !(5..=3600).contains(&self.keep_alive_s) {
            out.push("mqtt.keep_alive_s", self.keep_alive_s.to_string(), "must be within 5..3600".to_string());
        }
        if !(self.health_every_s >= 0.5 && self.health_every_s <= 3600.0) {
            out.push("mqtt.health_every_s", self.health_every_s.to_string(), "must be within 0.5..3600".to_string());
        }
        if !(self.state_every_s >= 0.1 && self.state_every_s <= 3600.0) {
            out.push("mqtt.state_every_s", self.state_every_s.to_string(), "must be within 0.1..3600".to_string());
        }
        if !(self.margin_m >= 0.0 && self.margin_m <= 5_000.0) {
            out.push("mqtt.margin_m", self.margin_m.to_string(), "must be within 0..5000".to_string());
        }
    }

    pub fn topics(&self) -> Topics {
        Topics { prefix: self.topic_prefix.clone(), zoom: self.tile_zoom }
    }

    /// The client options for every configured broker: id, credentials, TLS (files read now,
    /// each error naming its key and file) and the last will.
    pub fn options(
        &self,
        default_client_id: &str,
        will: Option<Outgoing>,
        resolve: impl Fn(&str) -> PathBuf,
    ) -> Result<Brokers, String> {
        let url = self.url.as_deref().ok_or("mqtt.url: no broker configured")?;
        let brokers = parse_broker_urls(url).map_err(|e| format!("mqtt.url {url:?}: {e}"))?;
        let mut out = Vec::with_capacity(brokers.len());
        for (i, b) in brokers.iter().enumerate() {
            let mut o = self.options_for(b, default_client_id, will.clone(), &resolve)?;
            // A clean session needs no id that survives the node: on a failover node the unit
            // connects as `<id>-<node>`, since a cluster holds the old id's session lock until
            // it has given up on the dead node (NATS 2.9: 5 s and more, measured), while a new
            // id is taken at once. [`Brokers::persistent`] keeps the one stable id instead.
            if i > 0 {
                let id = format!("{}-{i}", o.client_id());
                o.set_client_id(id);
            }
            out.push(o);
        }
        Ok(Brokers(out))
    }

    fn options_for(
        &self,
        broker: &BrokerUrl,
        default_client_id: &str,
        will: Option<Outgoing>,
        resolve: &impl Fn(&str) -> PathBuf,
    ) -> Result<MqttOptions, String> {
        let id = self.client_id.clone().unwrap_or_else(|| default_client_id.to_string());
        let mut o = MqttOptions::new(id, broker.host.clone(), broker.port);
        o.set_keep_alive(Duration::from_secs(self.keep_alive_s));
        o.set_clean_session(true);
        o.set_max_packet_size(64 * 1024, 64 * 1024);
        let read = |key: &str, v: &str| -> Result<Vec<u8>, String> {
            let p = resolve(v);
            std::fs::read(&p).map_err(|e| format!("{key} {}: {e}", p.display()))
        };
        if let Some(user) = &self.username {
            let password = match &self.password_file {
                Some(f) => {
                    String::from_utf8_lossy(&read("mqtt.password_file", f)?).lines().next().unwrap_or("").to_string()
                }
                None => String::new(),
            };
            o.set_credentials(user.clone(), password);
        }
        if broker.tls {
            install_crypto_provider();
            let ca = match &self.ca_file {
                Some(f) => read("mqtt.ca_file", f)?,
                None => return Err("mqtt.ca_file: mqtts:// needs the CA that signed the broker's certificate".into()),
            };
            let client_auth = match (&self.client_cert, &self.client_key) {
                (Some(c), Some(k)) => Some((read("mqtt.client_cert", c)?, read("mqtt.client_key", k)?)),
                _ => None,
            };
            o.set_transport(Transport::tls_with_config(TlsConfiguration::Simple { ca, alpn: None, client_auth }));
        }
        if let Some(w) = will {
            o.set_last_will(LastWill::new(w.topic, w.payload, qos_of(w.qos), w.retain));
        }
        Ok(o)
    }
}

/// rustls needs one process-wide crypto provider; ring builds everywhere Rust does.
#[allow(deprecated)] // ring has no post-quantum key exchange; the broker link does not need one.
pub(super) fn install_crypto_provider() {
    let _ = rustls::crypto::ring::default_provider().install_default();
}
