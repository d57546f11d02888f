//! Headless Chromium over the W3C WebDriver protocol (Debian's chromium + chromium-driver), for
//! the tests that look at a page as a person would.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

/// A child process killed when the test ends, however it ends.
pub struct Killed(pub Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub struct WebDriver {
    pub base: String,
    pub sid: String,
    _driver: Killed,
}

impl WebDriver {
    /// Starts chromedriver and a headless Chromium session with its profile in `profile`.
    pub fn start(profile: &std::path::Path) -> Self {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver (apt-get install chromium-driver)");
        let driver = Killed(driver);
        let base = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        while ureq::get(&format!("{base}/status")).call().is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update", "--disable-sync", "--window-size=1400,1000",
                     format!("--user-data-dir={}", profile.display())]}}}});
        let mut wd = Self { base, sid: String::new(), _driver: driver };
        wd.sid = wd.call("POST", "/session", Some(caps))["value"]["sessionId"].as_str().unwrap().to_string();
        wd
    }

    pub fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}{}", self.base, path);
        let r = match body {
            Some(b) => ureq::request(method, &url).send_json(b),
            None => ureq::request(method, &url).call(),
        };
        match r {
            Ok(resp) => resp.into_json().unwrap(),
            Err(ureq::Error::Status(code, resp)) => {
                panic!("webdriver {method} {path}: {code} {}", resp.into_string().unwrap_or_default())
            }
            Err(e) => panic!("webdriver {method} {path}: {e}"),
        }
    }

    /// POST /session/{sid}/`path`.
    pub fn post(&self, path: &str, body: Value) -> Value {
        self.call("POST", &format!("/session/{}/{path}", self.sid), Some(body))
    }

    pub fn open(&self, url: &str) {
        self.post("url", json!({"url": url}));
    }

    /// Runs `script` in the page and returns its value.
    pub fn eval(&self, script: &str) -> Value {
        self.post("execute/sync", json!({"script": script, "args": []}))["value"].clone()
    }

    /// The element's id for a CSS selector.
    pub fn element(&self, css: &str) -> String {
        let el = self.post("element", json!({"using": "css selector", "value": css}));
        el["value"].as_object().unwrap().values().next().unwrap().as_str().unwrap().to_string()
    }

    pub fn text(&self, css: &str) -> String {
        let id = self.element(css);
        self.call("GET", &format!("/session/{}/element/{id}/text", self.sid), None)["value"]
            .as_str()
            .unwrap_or("")
            .to_string()
    }

    /// Waits up to 20 s until the text at `css` satisfies `pred`; returns it.
    pub fn wait_for(&self, css: &str, pred: impl Fn(&str) -> bool, what: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let t = self.text(css);
            if pred(&t) {
                return t;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}; last {css}: {t:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for WebDriver {
    fn drop(&mut self) {
        if !self.sid.is_empty() {
            let _ = ureq::request("DELETE", &format!("{}/session/{}", self.base, self.sid)).call();
        }
    }
}
