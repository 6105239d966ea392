//! The operator's dashboard at `/`: one HTML page, its CSS and JavaScript inline and built
//! into the binary (no CDN, nothing fetched from elsewhere), drawing the site's lanes and
//! zones (`/api/v1/site`) as SVG, the live objects (`/api/v1/objects`, polled twice a second)
//! coloured by class with id, lane and speed, and the newest stored events (`/api/v1/events`)
//! with their rule, severity and DENM cause.

/// The page.
pub const PAGE: &str = include_str!("dashboard.html");
