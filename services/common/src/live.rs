//! Live settings: one request carries one whole change, validated completely before any of it
//! applies.
//!
//! A request's document is a patch of the method-settings tree restricted to the service's own
//! group (`{"observer":{"kalman":{"smoother_lag_s":0.3,"settle_s":2}}}`). The service merges it
//! into a copy of its settings with [`crate::settings_tree::apply_patch`] (every field checked,
//! alone and together), then builds its stage from the copy; only if all of that succeeds does
//! an `APPLY` swap the copy in, once, between two samples. A refused change alters nothing and
//! the answer names the field. `CHECK` does the same without applying and keeps what it built,
//! so the `APPLY` that follows (the second phase of a change across services) does not build
//! again. Every answer carries the service's effective settings.

use roadprof_estimator::methods::MethodSettings;
use roadprof_proto::{
    ServiceKind, SettingsRequest, SettingsResponse, settings_op, settings_status,
};
use serde_json::Value;

use crate::settings_tree::{self, FieldError, Scope};

/// The outcome of a request.
pub struct Outcome<B> {
    /// The answer.
    pub response: SettingsResponse,
    /// What the service's build made of the new settings, when an `APPLY` changed something
    /// (validated, built, and already recorded as the settings in effect).
    pub built: Option<B>,
}

/// The settings a service runs with, its group (`observer` or `classifier`), and a change
/// checked and built but not yet applied (`B`: what the service builds).
pub struct LiveSettings<B> {
    group: &'static str,
    /// Current settings.
    pub settings: MethodSettings,
    /// Changes applied so far.
    pub changes: u64,
    staged: Option<(MethodSettings, B)>,
}

/// Every error in one line (the response cuts it to its message length).
fn describe(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

impl<B> LiveSettings<B> {
    /// Settings of the `service` (its group of keys: `observer` or `classifier`) starting from
    /// `settings`.
    pub fn new(service: ServiceKind, settings: MethodSettings) -> Self {
        LiveSettings {
            group: service.name(),
            settings,
            changes: 0,
            staged: None,
        }
    }

    fn reply(&self, req: &SettingsRequest, status: u8, field: &str, msg: &str) -> Outcome<B> {
        let mut response = SettingsResponse::new(req.seq, status, field, msg);
        response.changes = self.changes;
        let doc = settings_tree::service_tree(&self.settings, self.group).to_string();
        if response.set_doc(&doc).is_err() {
            // Cannot happen with the settings of today (pinned by a test); say so if it does.
            response = SettingsResponse::new(
                req.seq,
                status,
                field,
                "effective settings too long for a settings message",
            );
            response.changes = self.changes;
        }
        Outcome {
            response,
            built: None,
        }
    }

    /// Handles `req` at once; `try_build` builds the service's stage from the candidate
    /// settings (so that an accepted change is one the service can run) and says why not
    /// otherwise. After an applied change, `Outcome::built` holds that build, and
    /// [`LiveSettings::settings`] the new settings. ([`LiveSettings::begin`] and
    /// [`LiveSettings::complete`] are the same in two halves, for a build done elsewhere.)
    pub fn handle(
        &mut self,
        req: &SettingsRequest,
        try_build: impl FnOnce(&MethodSettings) -> Result<B, String>,
    ) -> Outcome<B> {
        match self.begin(req) {
            Begun::Answered(outcome) => outcome,
            Begun::Build(change) => {
                let built = try_build(change.settings());
                self.complete(change, built)
            }
        }
    }

    /// The first half of [`LiveSettings::handle`]: validates `req` and answers it when nothing
    /// needs building (a `GET`, a refusal, no change, or the `APPLY` of a change a `CHECK`
    /// already built); otherwise returns the validated change, whose build the caller does (off
    /// the sample path) and hands to [`LiveSettings::complete`]. Nothing changes until then.
    pub fn begin(&mut self, req: &SettingsRequest) -> Begun<B> {
        let staged = self.staged.take();
        let apply = match req.op {
            settings_op::GET => {
                return Begun::Answered(self.reply(req, settings_status::OK, "", ""));
            }
            settings_op::CHECK => false,
            settings_op::APPLY => true,
            op => {
                return Begun::Answered(self.reply(
                    req,
                    settings_status::REJECTED,
                    "",
                    &format!("unknown op {op}"),
                ));
            }
        };
        let patch: Value = match serde_json::from_str(req.doc()) {
            Ok(p) => p,
            Err(e) => {
                return Begun::Answered(self.reply(
                    req,
                    settings_status::REJECTED,
                    "",
                    &format!("the change is not JSON: {e}"),
                ));
            }
        };
        if let Some(other) = settings_tree::services_of(&patch)
            .into_iter()
            .find(|s| *s != self.group)
        {
            let msg = format!(
                "this is the {0} service: a change is {{\"{0}\": {{...}}}}",
                self.group
            );
            return Begun::Answered(self.reply(req, settings_status::REJECTED, other, &msg));
        }
        let candidate = match settings_tree::apply_patch(&self.settings, &patch, None, Scope::Live)
        {
            Ok(c) => c,
            Err(errors) => {
                let status = if errors.iter().all(FieldError::is_unknown_field) {
                    settings_status::UNKNOWN_FIELD
                } else {
                    settings_status::REJECTED
                };
                let field = errors.first().map_or("", |e| e.field.as_str());
                return Begun::Answered(self.reply(req, status, field, &describe(&errors)));
            }
        };
        if candidate == self.settings {
            // Nothing changes: no rebuild, the state carries on.
            return Begun::Answered(self.reply(req, settings_status::OK, "", "unchanged"));
        }
        let change = PendingChange {
            request: *req,
            candidate,
            apply,
        };
        match staged {
            Some((s, built)) if s == change.candidate => {
                Begun::Answered(self.complete(change, Ok(built)))
            }
            _ => Begun::Build(change),
        }
    }

    /// The second half of [`LiveSettings::handle`]: answers `change` with what its build gave;
    /// an `APPLY` whose build succeeded becomes the settings in effect (and `Outcome::built`
    /// holds the build), a `CHECK`'s build is kept for the `APPLY` that follows.
    pub fn complete(&mut self, change: PendingChange, built: Result<B, String>) -> Outcome<B> {
        let req = &change.request;
        let built = match built {
            Ok(b) => b,
            Err(e) => {
                return self.reply(
                    req,
                    settings_status::REJECTED,
                    "",
                    &format!("does not build: {e}"),
                );
            }
        };
        if !change.apply {
            let out = self.reply(req, settings_status::OK, "", "checked, not applied");
            self.staged = Some((change.candidate, built));
            return out;
        }
        self.settings = change.candidate;
        self.changes += 1;
        let mut out = self.reply(req, settings_status::OK, "", "");
        out.built = Some(built);
        out
    }
}

/// What [`LiveSettings::begin`] made of a request.
// Both variants are kilobytes (a fixed-size reply, the settings); the value lives briefly on a
// rare path, so neither is boxed.
#[allow(clippy::large_enum_variant)]
pub enum Begun<B> {
    /// Answered: nothing to build.
    Answered(Outcome<B>),
    /// Validated; its build is to be done and handed to [`LiveSettings::complete`].
    Build(PendingChange),
}

/// A change validated by [`LiveSettings::begin`], waiting for its build.
#[derive(Debug, Clone)]
pub struct PendingChange {
    request: SettingsRequest,
    candidate: MethodSettings,
    apply: bool,
}

impl PendingChange {
    /// The settings to build: the service's settings with the change merged in, validated.
    pub fn settings(&self) -> &MethodSettings {
        &self.candidate
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use serde_json::json;

    fn req(op: u8, doc: Value) -> SettingsRequest {
        SettingsRequest::with_doc(op, &doc.to_string()).unwrap()
    }

    fn effective(r: &SettingsResponse) -> MethodSettings {
        let mut tree = settings_tree::to_tree(&MethodSettings::default());
        settings_tree::merge(&mut tree, serde_json::from_str(r.doc()).unwrap());
        settings_tree::from_tree(tree).unwrap()
    }

    #[test]
    fn one_request_changes_several_fields_at_once_and_builds_once() {
        let mut live = LiveSettings::new(ServiceKind::Observer, MethodSettings::default());
        let k0 = live.settings.observer.kalman.clone();
        let change = json!({"observer": {"kalman": {
            "smoother_lag_s": k0.smoother_lag_s + 0.05,
            "settle_s": k0.settle_s + 1.0
        }}});
        let mut builds = 0;
        let r = live.handle(&req(settings_op::APPLY, change), |_| {
            builds += 1;
            Ok(7)
        });
        assert_eq!(
            r.response.status,
            settings_status::OK,
            "{}",
            r.response.message()
        );
        assert_eq!(r.built, Some(7));
        assert_eq!(builds, 1);
        assert_eq!(live.changes, 1);
        assert_eq!(r.response.changes, 1);
        assert_eq!(
            live.settings.observer.kalman.smoother_lag_s,
            k0.smoother_lag_s + 0.05
        );
        assert_eq!(live.settings.observer.kalman.settle_s, k0.settle_s + 1.0);
        assert_eq!(effective(&r.response), live.settings);
    }

    #[test]
    fn a_change_with_one_bad_field_applies_nothing() {
        let mut live = LiveSettings::new(ServiceKind::Observer, MethodSettings::default());
        let before = live.settings.clone();
        let change = json!({"observer": {
            "kalman": {"smoother_lag_s": 0.1},
            "paper": {"lambda": -2.0}
        }});
        let r = live.handle(&req(settings_op::APPLY, change), |_| -> Result<(), _> {
            panic!("an invalid change is not built")
        });
        assert_eq!(r.response.status, settings_status::REJECTED);
        assert_eq!(r.response.field(), "observer.paper.lambda");
        assert!(
            r.response.message().contains("lambda"),
            "{}",
            r.response.message()
        );
        assert!(r.built.is_none());
        assert_eq!(live.settings, before);
        assert_eq!(live.changes, 0);
        assert_eq!(effective(&r.response), before);
    }

    #[test]
    fn refusals_name_what_and_why() {
        let mut live: LiveSettings<()> =
            LiveSettings::new(ServiceKind::Observer, MethodSettings::default());
        let before = live.settings.clone();
        let cases = [
            (
                json!({"classifier": {"spatial": {"block_m": 1}}}),
                settings_status::REJECTED,
                "classifier",
            ),
            (
                json!({"observer": {"kalman": {"nope": 1}}}),
                settings_status::UNKNOWN_FIELD,
                "observer.kalman.nope",
            ),
            (
                json!({"observer": {"kalman": {"noise_floor": "x"}}}),
                settings_status::REJECTED,
                "observer.kalman.noise_floor",
            ),
            (
                json!({"observer": {"kalman": {"speed_grid_points": 12.4}}}),
                settings_status::REJECTED,
                "observer.kalman.speed_grid_points",
            ),
            (
                json!({"observer": 1}),
                settings_status::REJECTED,
                "observer",
            ),
            (json!([1, 2]), settings_status::REJECTED, ""),
        ];
        for (doc, status, field) in cases {
            let r = live.handle(&req(settings_op::APPLY, doc.clone()), |_| Ok(()));
            assert_eq!(
                (r.response.status, r.response.field()),
                (status, field),
                "{doc}: {}",
                r.response.message()
            );
            assert!(!r.response.message().is_empty(), "{doc}");
        }
        let bad_json = SettingsRequest::with_doc(settings_op::APPLY, "{\"observer\":").unwrap();
        let r = live.handle(&bad_json, |_| Ok(()));
        assert!(
            r.response.message().contains("not JSON"),
            "{}",
            r.response.message()
        );
        let refused = live.handle(
            &req(
                settings_op::APPLY,
                json!({"observer": {"paper": {"lambda": 0.99}}}),
            ),
            |_| Err("no".into()),
        );
        assert_eq!(refused.response.status, settings_status::REJECTED);
        assert!(refused.response.message().contains("does not build: no"));
        assert_eq!(live.settings, before);
        assert_eq!(live.changes, 0);
    }

    #[test]
    fn check_applies_nothing_and_its_build_is_reused_by_the_apply() {
        let mut live = LiveSettings::new(ServiceKind::Classifier, MethodSettings::default());
        let before = live.settings.clone();
        let change = json!({"classifier": {"spatial": {"max_average_m": 21.0}}});
        let mut builds = 0;
        let r = live.handle(&req(settings_op::CHECK, change.clone()), |_| {
            builds += 1;
            Ok("built")
        });
        assert_eq!(r.response.status, settings_status::OK);
        assert!(r.built.is_none());
        assert_eq!(live.settings, before);
        assert_eq!(live.changes, 0);
        let r = live.handle(&req(settings_op::APPLY, change.clone()), |_| {
            builds += 1;
            Ok("again")
        });
        assert_eq!(r.built, Some("built"));
        assert_eq!(builds, 1);
        assert_eq!(live.settings.classifier.spatial.max_average_m, 21.0);
        // The same change again is no change: nothing to rebuild.
        let r = live.handle(&req(settings_op::APPLY, change), |_| Ok("no"));
        assert_eq!(r.response.status, settings_status::OK);
        assert!(r.built.is_none());
        assert_eq!(live.changes, 1);
        let get = live.handle(&SettingsRequest::get(), |_| Err("not called".into()));
        assert_eq!(effective(&get.response), live.settings);
        assert_eq!(get.response.changes, 1);
    }

    #[test]
    fn a_change_waiting_for_its_build_alters_nothing_and_a_failed_build_refuses_it() {
        let mut live: LiveSettings<&str> =
            LiveSettings::new(ServiceKind::Observer, MethodSettings::default());
        let before = live.settings.clone();
        let change = json!({"observer": {"kalman": {"settle_s": 7.0}}});
        let Begun::Build(pending) = live.begin(&req(settings_op::APPLY, change.clone())) else {
            panic!("a change needs a build");
        };
        assert_eq!(pending.settings().observer.kalman.settle_s, 7.0);
        assert_eq!(live.settings, before);
        let refused = live.complete(pending, Err("no gain".into()));
        assert_eq!(refused.response.status, settings_status::REJECTED);
        assert!(
            refused
                .response
                .message()
                .contains("does not build: no gain")
        );
        assert_eq!(live.settings, before);
        let Begun::Build(pending) = live.begin(&req(settings_op::APPLY, change)) else {
            panic!("a change needs a build");
        };
        let applied = live.complete(pending, Ok("built"));
        assert_eq!(applied.built, Some("built"));
        assert_eq!(applied.response.changes, 1);
        assert_eq!(live.settings.observer.kalman.settle_s, 7.0);
    }

    #[test]
    fn vehicle_owned_settings_are_not_live() {
        let mut live: LiveSettings<()> =
            LiveSettings::new(ServiceKind::Classifier, MethodSettings::default());
        let before = live.settings.clone();
        let r = live.handle(
            &req(
                settings_op::APPLY,
                json!({"classifier": {"spatial": {"road_scale": 0.5}}}),
            ),
            |_| Ok(()),
        );
        // Not a setting (the vehicle file sets it), and the answer says so.
        assert_eq!(r.response.status, settings_status::UNKNOWN_FIELD);
        assert_eq!(r.response.field(), "classifier.spatial.road_scale");
        assert!(
            r.response.message().contains("set from the vehicle file"),
            "{}",
            r.response.message()
        );
        assert_eq!(live.settings, before);
        assert_eq!(live.changes, 0);
    }

    #[test]
    fn effective_settings_fit_a_message_with_room_to_spare() {
        for kind in [ServiceKind::Observer, ServiceKind::Classifier] {
            let doc =
                settings_tree::service_tree(&MethodSettings::default(), kind.name()).to_string();
            assert!(
                doc.len() * 2 < roadprof_proto::SETTINGS_DOC_LEN,
                "{}: {} bytes",
                kind.name(),
                doc.len()
            );
        }
    }
}
