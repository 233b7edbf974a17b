//! The HMD's head pose and `XR_EXT_eye_gaze_interaction`'s gaze as kubi's trackers
//! ([`XrHead`], [`XrEyes`]), reading the state an [`super::XrSession`] shares with them.
//!
//! Must not: keep the session alive (they hold it weakly and report unavailable once it is
//! gone), or stamp samples with the runtime's clock (the stamp is the caller's `now_ns`).

use std::sync::{Mutex, Weak};

use openxr as xr;

use super::XrError;
use super::frames::gaze_ray_from_openxr;
use super::session::{XrCore, lock};
use crate::tracking::{
    DisplayedFrame, EyeSample, EyeTracker, HeadSample, HeadTracker, TrackingError,
};

/// The HMD's pose as a [`HeadTracker`]: the `VIEW` space in `LOCAL` at the predicted display time
/// of the frame about to be drawn. Reading it begins that frame (`xrWaitFrame` paces the caller to
/// the display), so the head pose and the rendered frame belong together. The stamp is the
/// caller's `now_ns` (the OpenXR time base is not the host's wall clock).
#[derive(Debug, Clone)]
pub struct XrHead {
    pub(super) core: Weak<Mutex<XrCore>>,
}

fn closed() -> TrackingError {
    TrackingError::Unavailable("the OpenXR session is closed".into())
}

fn tracking(e: XrError) -> TrackingError {
    match e {
        XrError::SessionEnded => closed(),
        other => TrackingError::Unavailable(other.to_string()),
    }
}

impl HeadTracker for XrHead {
    fn head(&mut self, now_ns: u64) -> Result<HeadSample, TrackingError> {
        let core = self.core.upgrade().ok_or_else(closed)?;
        let mut c = lock(&core).map_err(tracking)?;
        let frame = c.begin_frame().map_err(tracking)?.ok_or_else(|| {
            TrackingError::Unavailable("the OpenXR session is not running".into())
        })?;
        let pose = frame.head.ok_or(TrackingError::Lost)?;
        Ok(HeadSample {
            pose,
            stamp_ns: now_ns,
        })
    }
}

/// `XR_EXT_eye_gaze_interaction` as an [`EyeTracker`]: the gaze pose located in the `VIEW` space
/// at the display time of the last ended frame (the one the operator just saw). The extension
/// gives one combined gaze ray, not one per eye: both eyes get the same direction (parallel
/// rays, so both images' gaze pixels assume fixation far away). Without the extension every call
/// returns [`TrackingError::Unavailable`].
#[derive(Debug, Clone)]
pub struct XrEyes {
    pub(super) core: Weak<Mutex<XrCore>>,
}

impl EyeTracker for XrEyes {
    fn eyes(
        &mut self,
        now_ns: u64,
        _head: &HeadSample,
        _view: Option<&DisplayedFrame>,
    ) -> Result<EyeSample, TrackingError> {
        let core = self.core.upgrade().ok_or_else(closed)?;
        let c = lock(&core).map_err(tracking)?;
        let Some(g) = &c.gaze else {
            return Err(TrackingError::Unavailable(
                "XR_EXT_eye_gaze_interaction is not supported by this runtime/HMD".into(),
            ));
        };
        let time = c
            .last_display_time
            .or(c.pending.map(|p| p.state.predicted_display_time))
            .ok_or_else(|| TrackingError::Unavailable("no frame displayed yet".into()))?;
        let active = g
            .action
            .is_active(&c.session, xr::Path::NULL)
            .map_err(|e| TrackingError::Unavailable(format!("xrGetActionStatePose: {e}")))?;
        if !active {
            return Err(TrackingError::Unavailable(
                "the eye gaze action is not active (eye tracker off or not calibrated)".into(),
            ));
        }
        let loc = g
            .space
            .locate(&c.view_space, time)
            .map_err(|e| TrackingError::Unavailable(format!("xrLocateSpace: {e}")))?;
        let flags = loc.location_flags;
        if !flags.contains(xr::SpaceLocationFlags::ORIENTATION_VALID) {
            return Err(TrackingError::Lost);
        }
        let ray = gaze_ray_from_openxr(&loc.pose)?;
        Ok(EyeSample {
            rays: [ray, ray],
            valid: flags.contains(xr::SpaceLocationFlags::ORIENTATION_TRACKED),
            stamp_ns: now_ns,
        })
    }
}
