//! The command line the examples share: `--connect ENDPOINT` (repeatable), `--robot NAME` and
//! a few `--name value` options of each example. It opens a peer session that only connects
//! (it listens nowhere) with multicast scouting off, so an example reaches exactly the
//! endpoints it is given. Not an example itself (a folder without `main.rs`).

use std::collections::HashMap;

use anyhow::{Context, Result, bail};
use kubi_link::{Link, LinkConfig, SessionMode};

/// The parsed command line.
#[derive(Debug)]
pub struct Args {
    /// Zenoh endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// The robot's name (its keys live under `kubi/<robot>/`).
    pub robot: String,
    options: HashMap<String, String>,
}

impl Args {
    /// Parse `std::env::args`; `known` are the example's own options (each takes a value).
    pub fn parse(known: &[&str]) -> Result<Args> {
        let mut a = Args {
            connect: Vec::new(),
            robot: "sim".to_owned(),
            options: HashMap::new(),
        };
        let mut it = std::env::args().skip(1);
        while let Some(flag) = it.next() {
            let name = flag.strip_prefix("--").unwrap_or(&flag).to_owned();
            let value = it.next().with_context(|| format!("{flag} needs a value"))?;
            match name.as_str() {
                "connect" => a.connect.push(value),
                "robot" => a.robot = value,
                n if known.contains(&n) => {
                    a.options.insert(name, value);
                }
                _ => bail!(
                    "unknown option {flag} (--connect ENDPOINT, --robot NAME, --{})",
                    known.join(", --")
                ),
            }
        }
        if a.connect.is_empty() {
            bail!("give the robot's endpoint: --connect tcp/127.0.0.1:7447");
        }
        Ok(a)
    }

    /// Option `name` parsed, or `default`.
    pub fn get<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T>
    where
        T::Err: std::error::Error + Send + Sync + 'static,
    {
        match self.options.get(name) {
            Some(v) => v.parse().with_context(|| format!("--{name} {v}")),
            None => Ok(default),
        }
    }

    /// Open the session: a peer that connects to `--connect` and listens nowhere, no scouting.
    pub async fn open(&self) -> Result<Link> {
        let config = LinkConfig {
            mode: SessionMode::Peer,
            listen: Vec::new(),
            connect: self.connect.clone(),
            multicast_scouting: false,
        };
        let link = Link::open(&config)
            .await
            .with_context(|| format!("connecting to {:?}", self.connect))?;
        let peers = self.connect.len();
        if !link
            .wait_for_peers(peers, std::time::Duration::from_secs(5))
            .await
        {
            bail!(
                "no session at {:?} within 5 s (is it running?)",
                self.connect
            );
        }
        Ok(link)
    }
}
