//! A V4L2 camera (Linux): grey (`GREY`) or `YUYV` frames, whose Y channel is the grey image,
//! captured by memory-mapped streaming.
//!
//! Built on the `linuxvideo` crate: pure Rust over `libc` ioctls with hand-written kernel
//! structs, so the build needs no bindgen or libclang (the `v4l` crate's default `v4l2-sys`
//! backend runs bindgen at build time). Its stream API does not hand out the driver's buffer
//! timestamp, so [`Frame::captured`] is the instant `poll` reported the buffer ready: the
//! end of readout plus the kernel's wake-up latency, an upper bound on the exposure time.
//!
//! A camera that stops delivering does not hang the loop: [`V4l2Camera::grab`] waits at most
//! `timeout` (default: 10 frame periods, at least 1 s).

use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, CapabilityFlags, Device, Fract};

use super::{CameraError, CameraSource, Frame};
use crate::vision::GreyImage;

/// What to open.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Settings {
    /// Device node, e.g. `/dev/video0`.
    pub device: String,
    /// Frame width (px); the driver must give exactly this.
    pub width: u32,
    /// Frame height (px); the driver must give exactly this.
    pub height: u32,
    /// Requested frame rate (Hz); the driver picks the nearest it supports.
    pub rate_hz: f64,
}

/// The pixel layouts read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelLayout {
    /// 8-bit grey, one byte per pixel.
    Grey,
    /// 4:2:2 `Y0 U Y1 V`, two bytes per pixel; the grey image is Y.
    Yuyv,
}

impl PixelLayout {
    fn fourcc(self) -> PixelFormat {
        match self {
            PixelLayout::Grey => PixelFormat::from_fourcc(*b"GREY"),
            PixelLayout::Yuyv => PixelFormat::YUYV,
        }
    }

    fn bytes_per_pixel(self) -> usize {
        match self {
            PixelLayout::Grey => 1,
            PixelLayout::Yuyv => 2,
        }
    }
}

/// A streaming V4L2 capture device.
pub struct V4l2Camera {
    device: String,
    stream: ReadStream,
    layout: PixelLayout,
    width: u32,
    height: u32,
    stride: usize,
    rate_hz: f64,
    index: u64,
    /// Longest wait for one frame.
    pub timeout: Duration,
}

impl V4l2Camera {
    /// Opens `settings.device`, negotiates GREY (preferred) or YUYV at exactly the requested
    /// size, asks for the rate and starts streaming.
    pub fn open(settings: &V4l2Settings) -> Result<V4l2Camera, CameraError> {
        let name = settings.device.clone();
        let fail = |reason: String| CameraError::Failed {
            source_name: name.clone(),
            reason,
        };
        if !(settings.rate_hz.is_finite() && settings.rate_hz > 0.0) {
            return Err(fail(format!(
                "frame rate {} Hz must be positive",
                settings.rate_hz
            )));
        }
        let device = Device::open(&settings.device).map_err(|e| {
            if e.raw_os_error() == Some(libc::ENOTTY) {
                fail(format!("not a V4L2 video device ({e})"))
            } else {
                fail(format!("cannot open: {e}"))
            }
        })?;
        let caps = device
            .capabilities()
            .map_err(|e| fail(format!("cannot query capabilities: {e}")))?
            .device_capabilities();
        if !caps.contains(CapabilityFlags::VIDEO_CAPTURE) {
            return Err(fail("not a video capture device".into()));
        }
        if !caps.contains(CapabilityFlags::STREAMING) {
            return Err(fail("the driver does not support streaming I/O".into()));
        }
        let offered: Vec<PixelFormat> = device
            .formats(BufType::VIDEO_CAPTURE)
            .filter_map(Result::ok)
            .map(|d| d.pixel_format())
            .collect();
        let layout = [PixelLayout::Grey, PixelLayout::Yuyv]
            .into_iter()
            .find(|l| offered.contains(&l.fourcc()))
            .ok_or_else(|| {
                let list: Vec<String> = offered.iter().map(|f| f.to_string()).collect();
                fail(format!(
                    "offers neither GREY nor YUYV (it offers: {})",
                    if list.is_empty() {
                        "nothing".into()
                    } else {
                        list.join(", ")
                    }
                ))
            })?;
        let capture = device
            .video_capture(PixFormat::new(
                settings.width,
                settings.height,
                layout.fourcc(),
            ))
            .map_err(|e| fail(format!("cannot set the {:?} format: {e}", layout)))?;
        let fmt = capture.format();
        if fmt.pixel_format() != layout.fourcc() {
            return Err(fail(format!(
                "asked for {}, the driver gives {}",
                layout.fourcc(),
                fmt.pixel_format()
            )));
        }
        if (fmt.width(), fmt.height()) != (settings.width, settings.height) {
            return Err(fail(format!(
                "asked for {}x{}, the driver gives {}x{} (set the configured size to one it supports)",
                settings.width,
                settings.height,
                fmt.width(),
                fmt.height()
            )));
        }
        let stride =
            (fmt.bytes_per_line() as usize).max(settings.width as usize * layout.bytes_per_pixel());
        // Seconds per frame as a fraction with millisecond-resolution rates.
        let requested = Fract::new(1000, (settings.rate_hz * 1000.0).round().max(1.0) as u32);
        let rate_hz = match capture.set_frame_interval(requested) {
            Ok(got) if got.numerator() > 0 && got.denominator() > 0 => {
                f64::from(got.denominator()) / f64::from(got.numerator())
            }
            // Drivers without frame-interval control run at their own rate.
            _ => settings.rate_hz,
        };
        let stream = capture
            .into_stream()
            .map_err(|e| fail(format!("cannot start mmap streaming: {e}")))?;
        Ok(V4l2Camera {
            device: name,
            stream,
            layout,
            width: settings.width,
            height: settings.height,
            stride,
            rate_hz,
            index: 0,
            timeout: Duration::from_secs_f64((10.0 / rate_hz).max(1.0)),
        })
    }

    /// The pixel layout negotiated.
    pub fn layout(&self) -> PixelLayout {
        self.layout
    }

    fn fail(&self, reason: String) -> CameraError {
        CameraError::Failed {
            source_name: self.device.clone(),
            reason,
        }
    }

    /// Waits until a buffer is ready or `deadline` passes; returns when it became ready.
    fn wait_ready(&self, deadline: Instant) -> Result<Instant, CameraError> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(self.fail(format!("no frame within {} ms", self.timeout.as_millis())));
            }
            let mut pfd = libc::pollfd {
                fd: self.stream.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            let ms = left.as_millis().clamp(1, i32::MAX as u128) as i32;
            // SAFETY: one valid pollfd for the duration of the call.
            let n = unsafe { libc::poll(&mut pfd, 1, ms) };
            if n < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(self.fail(format!("poll: {e}")));
            }
            if n > 0 {
                if pfd.revents & (libc::POLLERR | libc::POLLHUP) != 0 {
                    return Err(self.fail("device error or disconnected".into()));
                }
                return Ok(Instant::now());
            }
        }
    }
}

impl CameraSource for V4l2Camera {
    fn name(&self) -> String {
        self.device.clone()
    }

    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    fn grab(&mut self) -> Result<Frame, CameraError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            let captured = self.wait_ready(deadline)?;
            let (w, h, stride, layout) = (
                self.width as usize,
                self.height as usize,
                self.stride,
                self.layout,
            );
            let image = self
                .stream
                .dequeue(|buf| {
                    // A buffer the driver flags as corrupt is dropped, like a lost frame.
                    Ok((!buf.is_error()).then(|| to_grey(&buf, w, h, stride, layout)))
                })
                .map_err(|e| self.fail(format!("dequeue: {e}")))?;
            match image {
                None => continue,
                Some(None) => {
                    return Err(self.fail(format!(
                        "short frame: fewer than {} bytes for {w}x{h} {layout:?}",
                        stride * h
                    )))
                }
                Some(Some(image)) => {
                    let index = self.index;
                    self.index += 1;
                    return Ok(Frame {
                        image,
                        captured,
                        index,
                    });
                }
            }
        }
    }
}

/// The grey image in a frame buffer of `layout` with rows `stride` bytes apart; None if the
/// buffer is too short.
pub fn to_grey(
    data: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    layout: PixelLayout,
) -> Option<GreyImage> {
    let row_bytes = width * layout.bytes_per_pixel();
    if stride < row_bytes || height == 0 || data.len() < stride * (height - 1) + row_bytes {
        return None;
    }
    let mut px = Vec::with_capacity(width * height);
    for v in 0..height {
        let row = &data[v * stride..v * stride + row_bytes];
        match layout {
            PixelLayout::Grey => px.extend(row.iter().map(|&b| f32::from(b))),
            // Y0 U Y1 V: the luma bytes are the even ones.
            PixelLayout::Yuyv => px.extend(row.iter().step_by(2).map(|&b| f32::from(b))),
        }
    }
    GreyImage::from_vec(width, height, px)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_gives_the_luma_bytes() {
        // 4x2 pixels, stride 10 bytes (2 bytes of padding per row).
        let data = [
            10, 128, 20, 129, 30, 130, 40, 131, 0xEE, 0xEE, //
            50, 1, 60, 2, 70, 3, 255, 4, 0xEE, 0xEE,
        ];
        let g = to_grey(&data, 4, 2, 10, PixelLayout::Yuyv).unwrap();
        assert_eq!(g.data(), &[10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 255.0]);
        // The last row's padding may be missing; one byte fewer is too short.
        assert!(to_grey(&data[..18], 4, 2, 10, PixelLayout::Yuyv).is_some());
        assert!(to_grey(&data[..17], 4, 2, 10, PixelLayout::Yuyv).is_none());
        // A stride shorter than a row is rejected, not misread.
        assert!(to_grey(&data, 4, 2, 6, PixelLayout::Yuyv).is_none());
    }

    #[test]
    fn grey_rows_honour_the_stride() {
        let data = [1, 2, 3, 99, 4, 5, 6, 99];
        let g = to_grey(&data, 3, 2, 4, PixelLayout::Grey).unwrap();
        assert_eq!(g.data(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!((g.width(), g.height()), (3, 2));
    }

    fn open_err(device: &str) -> String {
        match V4l2Camera::open(&V4l2Settings {
            device: device.into(),
            width: 640,
            height: 480,
            rate_hz: 30.0,
        }) {
            Ok(_) => panic!("{device} opened as a camera"),
            Err(e @ CameraError::Failed { .. }) => e.to_string(),
            Err(e) => panic!("{device}: wrong error {e}"),
        }
    }

    #[test]
    fn a_missing_device_is_named() {
        let e = open_err("/dev/video99");
        assert!(e.starts_with("/dev/video99: cannot open: "), "{e}");
        assert!(e.contains("No such file"), "{e}");
    }

    #[test]
    fn a_file_that_is_not_a_camera_is_named() {
        let e = open_err("/dev/null");
        assert!(e.starts_with("/dev/null: not a V4L2 video device"), "{e}");
        let file = tempfile::NamedTempFile::new().unwrap();
        let path = file.path().to_str().unwrap().to_string();
        let e = open_err(&path);
        assert!(
            e.starts_with(&format!("{path}: not a V4L2 video device")),
            "{e}"
        );
    }
}
