//! A rosbridge v2 compatible gateway between tracker clients (the browser shell, roslibjs, roslibpy)
//! and a robot, enforcing velocity safety whatever the clients do.
//!
//! * [`protocol`]: the rosbridge v2 ops this gateway speaks, parsed and validated;
//! * [`admission`]: the connection cap with its reserve, failed-token throttling, token checks;
//! * [`origin`]: browser `Origin` checks on parsed scheme, host and port;
//! * [`buffers`]: byte budgets for inbound frames and outgoing queues;
//! * [`logs`]: rate-limited log lines (a client's flood of messages is not a flood of log);
//! * [`secret`]: tokens that never print, and URLs with their credentials redacted;
//! * [`web`]: the static files (`--web`), confined to their folder, with security headers;
//! * [`msgs`]: `geometry_msgs/Twist`, `nav_msgs/Odometry` (subset), `std_msgs` helpers;
//! * [`safety`]: limits, the glob allow-lists, the per-connection rate limit;
//! * [`robot`]: the backend trait, the simulated differential-drive robot;
//! * [`upstream`]: a real robot's rosbridge_server as the backend;
//! * [`hub`]: the shared state (commanding client, watchdog, e-stop, topics) and the control loop;
//! * [`server`]: the server (accept loop, timeouts; the handshake's admission, websocket
//!   connections and their ops in its own files).
pub mod admission;
pub mod buffers;
pub mod hub;
pub mod logs;
pub mod msgs;
pub mod origin;
pub mod protocol;
pub mod robot;
pub mod safety;
pub mod secret;
pub mod server;
pub mod upstream;
pub mod web;

pub use hub::{GatewayConfig, Hub};
pub use server::{serve, ServeError, Server};
