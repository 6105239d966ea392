//! The operator's dashboard at `/`: one HTML page, its CSS and JavaScript inline and built
//! into the binary (no CDN, nothing fetched from elsewhere), drawing the site's lanes and
//! zones (`/api/v1/site`) as SVG, the live objects (every frame the `/api/v1/stream` sends;
//! `/api/v1/objects` on load and while the stream is not open) coloured by class with id,
//! lane and speed, the newest stored events (`/api/v1/events`,
//! redrawn as soon as `/api/v1/stream` sends a transition) with their rule, severity and DENM
//! cause, each opening its explain (`/api/v1/events/{id}/explain`) when clicked, and the last
//! hour's series (`/api/v1/series`: objects per lane, mean speed, events per rule) as SVG
//! line charts.

/// The page.
pub const PAGE: &str = include_str!("dashboard.html");
