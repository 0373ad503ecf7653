//! The live camera for the page while no run's vision pipeline owns the camera: a thread
//! that grabs frames at the camera's rate (a rendered camera renders from the joints the
//! loop last read), and the JPEG the page fetches. During a run the pipeline's capture
//! thread publishes its frames instead ([`crate::servo::live::Hooks::frame`]).

use super::{lock, Station};
use crate::camera::CameraSource;
use crate::vision::GreyImage;
use std::sync::Arc;
use std::time::Duration;

/// Grabs frames for the page until the process ends.
pub fn run(st: &Arc<Station>) {
    let mut camera: Option<Box<dyn CameraSource>> = None;
    while !st.closing() {
        if st.vision_active() {
            // The run's pipeline opens the camera itself: one owner at a time.
            camera = None;
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        let cam = match &mut camera {
            Some(c) => c,
            None => match crate::servo::arm::open_camera(&st.arm, &st.shared.q) {
                Ok(c) => camera.insert(c),
                Err(e) => {
                    lock(&st.shared.view).message = format!("camera: {e:#}");
                    std::thread::sleep(Duration::from_secs(1));
                    continue;
                }
            },
        };
        match cam.grab() {
            Ok(f) => {
                if !st.vision_active() {
                    st.shared.publish(f.image);
                }
            }
            Err(e) => {
                lock(&st.shared.view).message = format!("camera: {e}");
                camera = None;
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    }
}

/// A frame as JPEG, for the page.
pub fn jpeg(img: &GreyImage) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80);
    img.to_gray().write_with_encoder(enc)?;
    Ok(out)
}
