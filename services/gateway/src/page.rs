//! The live page at `GET /`: class per corner and the car's fused class (as of the page's
//! load), the Gd(n0) track over the ISO 8608 class bands, updated by server-sent events
//! (`/api/v1/events`).
//!
//! One self-contained HTML file (inline CSS and JS, an SVG drawn by the script; no external
//! assets, so it works on a vehicle without internet). The gateway renders each corner's
//! current class into the HTML itself, so the page shows the state even before (or without)
//! its script running, and a DOM dump of the loaded page has every corner's class.

use crate::http::state_body;
use crate::hub::{Shared, state_message};
use crate::model::Corner;

const TEMPLATE: &str = include_str!("page.html");

/// The page with the current states filled in.
pub fn render(shared: &Shared) -> String {
    let mut body = state_body(shared);
    let track = shared.track();
    if let serde_json::Value::Object(map) = &mut body {
        let history: serde_json::Map<String, serde_json::Value> = Corner::ALL
            .iter()
            .map(|c| (c.name().to_string(), serde_json::json!(track[c.index()])))
            .collect();
        map.insert("track".into(), serde_json::Value::Object(history));
    }
    let states = shared.states();
    let mut cards = String::new();
    for corner in Corner::ALL {
        let s = states
            .iter()
            .find(|s| s.corner == corner)
            .map(|s| state_message(shared.vehicle(), s));
        let class = s.as_ref().and_then(|m| m.class).map_or('-', |c| c.letter());
        let corner = corner.name();
        cards.push_str(&format!(
            r#"<div class="corner" id="corner-{corner}"><h2>{corner}</h2><div class="class" id="class-{corner}">{class}</div><div class="detail" id="detail-{corner}">{}</div></div>"#,
            if s.is_some() { "" } else { "no data yet" }
        ));
    }
    // The car: the class fused from the corners at the front axle (the vehicle service).
    let car = shared.vehicle_message();
    let class = car
        .as_ref()
        .and_then(|m| m.class)
        .map_or('-', |c| c.letter());
    let detail = car.as_ref().map_or("no data yet".to_string(), |m| {
        let place = match (m.lat_deg, m.lon_deg) {
            (Some(lat), Some(lon)) => format!(", at {lat:.5}, {lon:.5}"),
            _ => String::new(),
        };
        format!(
            "{} corners{}{place}",
            m.corners.len(),
            if m.rear_confirmed {
                ", rear confirmed"
            } else {
                ""
            }
        )
    });
    cards.push_str(&format!(
        r#"<div class="corner" id="corner-vehicle"><h2>car</h2><div class="class" id="class-vehicle">{class}</div><div class="detail" id="detail-vehicle">{detail}</div></div>"#
    ));
    // The JSON holds only numbers, fixed words and the validated vehicle id, but a `</` inside a
    // script element would end it: escape it anyway.
    let json = body.to_string().replace("</", "<\\/");
    TEMPLATE
        .replace("{{VEHICLE}}", shared.vehicle())
        .replace("{{CARDS}}", &cards)
        .replace("{{INITIAL_JSON}}", &json)
}
