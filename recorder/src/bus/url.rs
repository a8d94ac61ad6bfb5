//! Bus addresses, `scheme://…` (the table in [`crate::bus`]), and opening the backend one
//! names.

use std::fmt;

use super::{guard, Bus, BusError};

/// A parsed bus address (see the module table).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusUrl {
    /// `socketcan://IFACE`, or `socketcan://IFACE?timestamps=hardware` to also log the
    /// adapter's hardware receive timestamps where the interface has them.
    SocketCan {
        /// Interface name, e.g. `can0`, `vcan0`.
        iface: String,
        /// Ask for hardware receive timestamps (`SO_TIMESTAMPING`) beside the kernel's.
        hardware_timestamps: bool,
    },
    /// `socketcand://HOST:PORT/CHANNEL`
    Socketcand {
        /// Host name or address.
        host: String,
        /// TCP port.
        port: u16,
        /// The server-side channel (interface) to open, e.g. `can0`.
        channel: String,
    },
    /// `sim://NAME`: the in-process simulated machine's bus.
    Sim {
        /// A name for logs; the hub itself is passed in process.
        name: String,
    },
}

impl BusUrl {
    /// Parses `socketcan://IFACE`, `socketcand://HOST:PORT/CHANNEL` or `sim://NAME`.
    pub fn parse(url: &str) -> Result<Self, BusError> {
        let bad = |reason: &str| BusError::InvalidUrl {
            url: url.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = url.split_once("://").ok_or_else(|| {
            bad("expected socketcan://IFACE, socketcand://HOST:PORT/CHANNEL or sim://NAME")
        })?;
        match scheme {
            "socketcan" => {
                let (iface, query) = match rest.split_once('?') {
                    Some((i, q)) => (i, Some(q)),
                    None => (rest, None),
                };
                if iface.is_empty() || iface.contains('/') || iface.len() > 15 {
                    return Err(bad(
                        "expected socketcan://IFACE with an interface name of 1 to 15 characters",
                    ));
                }
                let hardware_timestamps = match query {
                    None | Some("timestamps=kernel") => false,
                    Some("timestamps=hardware") => true,
                    Some(_) => return Err(bad(
                        "the only option is ?timestamps=kernel (default) or ?timestamps=hardware",
                    )),
                };
                Ok(BusUrl::SocketCan {
                    iface: iface.to_string(),
                    hardware_timestamps,
                })
            }
            "socketcand" => {
                let (hostport, channel) = rest
                    .split_once('/')
                    .ok_or_else(|| bad("expected socketcand://HOST:PORT/CHANNEL"))?;
                if channel.is_empty() || channel.contains(['/', ' ', '<', '>']) {
                    return Err(bad("the channel must be a plain interface name, e.g. can0"));
                }
                let (host, port) = hostport
                    .rsplit_once(':')
                    .ok_or_else(|| bad("missing :PORT, expected socketcand://HOST:PORT/CHANNEL"))?;
                let host = host.trim_start_matches('[').trim_end_matches(']');
                if host.is_empty() {
                    return Err(bad("missing host"));
                }
                let port = port
                    .parse::<u16>()
                    .map_err(|_| bad("the port must be a number from 0 to 65535"))?;
                Ok(BusUrl::Socketcand {
                    host: host.to_string(),
                    port,
                    channel: channel.to_string(),
                })
            }
            "sim" => Ok(BusUrl::Sim {
                name: rest.to_string(),
            }),
            _ => Err(bad(
                "unknown scheme; expected socketcan://, socketcand:// or sim://",
            )),
        }
    }

    /// Opens the backend. `sim://` buses live in process: create them with
    /// [`crate::bus::hub::Hub::endpoint`], this returns [`BusError::Unsupported`].
    pub fn open(&self) -> Result<Box<dyn Bus>, BusError> {
        match self {
            BusUrl::SocketCan {
                iface,
                hardware_timestamps,
            } => open_socketcan(iface, *hardware_timestamps),
            BusUrl::Socketcand {
                host,
                port,
                channel,
            } => {
                let c = crate::bus::socketcand::SocketcandClient::connect(
                    (host.as_str(), *port),
                    channel,
                    crate::bus::socketcand::ClientConfig::default(),
                )?;
                Ok(Box::new(c))
            }
            BusUrl::Sim { name } => Err(BusError::Unsupported(format!(
                "sim://{name} is an in-process bus: create it with Hub::endpoint()"
            ))),
        }
    }

    /// Opens the backend and wraps it with [`guard`] before returning it, so
    /// no caller ever holds the unguarded bus: sends of identifiers not in
    /// `allowed` fail with [`BusError::NotAllowed`], and with `listen_only`
    /// every send fails with [`BusError::ListenOnly`] without reaching the
    /// transport.
    pub fn open_guarded(
        &self,
        allowed: &[(u32, bool)],
        listen_only: bool,
    ) -> Result<Box<dyn Bus>, BusError> {
        Ok(Box::new(guard(self.open()?, allowed, listen_only)))
    }
}

impl fmt::Display for BusUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusUrl::SocketCan {
                iface,
                hardware_timestamps: false,
            } => write!(f, "socketcan://{iface}"),
            BusUrl::SocketCan {
                iface,
                hardware_timestamps: true,
            } => write!(f, "socketcan://{iface}?timestamps=hardware"),
            BusUrl::Socketcand {
                host,
                port,
                channel,
            } => {
                if host.contains(':') {
                    write!(f, "socketcand://[{host}]:{port}/{channel}")
                } else {
                    write!(f, "socketcand://{host}:{port}/{channel}")
                }
            }
            BusUrl::Sim { name } => write!(f, "sim://{name}"),
        }
    }
}

#[cfg(target_os = "linux")]
fn open_socketcan(iface: &str, hardware_timestamps: bool) -> Result<Box<dyn Bus>, BusError> {
    use crate::bus::socketcan::{SocketCanBus, SocketCanConfig, TimestampMode};
    let config = SocketCanConfig {
        timestamps: if hardware_timestamps {
            TimestampMode::Hardware
        } else {
            TimestampMode::Kernel
        },
        ..SocketCanConfig::default()
    };
    Ok(Box::new(SocketCanBus::open_with(iface, config)?))
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(iface: &str, _hardware_timestamps: bool) -> Result<Box<dyn Bus>, BusError> {
    Err(BusError::Unsupported(format!(
        "socketcan://{iface}: SocketCAN exists only on Linux"
    )))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn parse_urls() {
        assert_eq!(
            BusUrl::parse("socketcan://vcan0").unwrap(),
            BusUrl::SocketCan {
                iface: "vcan0".into(),
                hardware_timestamps: false,
            }
        );
        let hw = BusUrl::parse("socketcan://can1?timestamps=hardware").unwrap();
        assert_eq!(
            hw,
            BusUrl::SocketCan {
                iface: "can1".into(),
                hardware_timestamps: true,
            }
        );
        assert_eq!(hw.to_string(), "socketcan://can1?timestamps=hardware");
        assert_eq!(BusUrl::parse(&hw.to_string()).unwrap(), hw);
        for bad in [
            "socketcan://can0?",
            "socketcan://can0?timestamps=gps",
            "socketcan://?timestamps=hardware",
        ] {
            assert!(BusUrl::parse(bad).is_err(), "{bad}");
        }
        let u = BusUrl::parse("socketcand://127.0.0.1:29536/can0").unwrap();
        assert_eq!(
            u,
            BusUrl::Socketcand {
                host: "127.0.0.1".into(),
                port: 29536,
                channel: "can0".into()
            }
        );
        assert_eq!(u.to_string(), "socketcand://127.0.0.1:29536/can0");
        let v6 = BusUrl::parse("socketcand://[::1]:5/can1").unwrap();
        assert_eq!(v6.to_string(), "socketcand://[::1]:5/can1");
        assert!(matches!(
            BusUrl::parse("sim://machine").unwrap(),
            BusUrl::Sim { .. }
        ));
        for bad in [
            "can0",
            "socketcan://",
            "socketcand://host/can0",
            "socketcand://host:99999/can0",
            "socketcand://host:1/",
            "socketcand://:1/can0",
            "foo://x",
        ] {
            let e = BusUrl::parse(bad).unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
        assert!(matches!(
            BusUrl::parse("sim://x").unwrap().open(),
            Err(BusError::Unsupported(_))
        ));
    }

    #[test]
    fn open_guarded_reports_open_errors() {
        assert!(matches!(
            BusUrl::parse("sim://x")
                .unwrap()
                .open_guarded(&[(1, false)], false),
            Err(BusError::Unsupported(_))
        ));
    }
}
