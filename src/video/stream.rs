//! Every frame of a clip once, in order, for `stream`: one by one on the caller's thread
//! ([`FrameStream`]), or decoded ahead on a thread of its own ([`FramesAhead`]).

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::error::VideoError;
use crate::video::convert::Converter;
use crate::video::decode::VideoDecoder;
use crate::video::frame::{Frame, RgbView, FRAME_DIR_FPS};
use crate::video::frame_dir::{list_frame_dir, load_image};
use crate::video::window::io_error;

/// The frames of a clip one by one, in display order, each decoded once; nothing is kept
/// behind the caller's back, so memory does not grow with the length of the clip.
///
/// Decoding is the same as [`read_window`](crate::video::read_window)'s (one decode path): the n-th frame here is
/// bit-identical to frame n of a window, index and timestamp included. A frame directory is
/// read one image at a time (all headers are checked when it is opened).
pub struct FrameStream {
    path: PathBuf,
    source: Source,
    converter: Converter,
}

enum Source {
    Video(Box<VideoDecoder>),
    Dir { images: Vec<PathBuf>, next: u64 },
}

/// Where a frame that was skipped (decoded but not converted to RGB) stood.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    pub index: u64,
    pub timestamp_s: f64,
}

/// Open `path` (a video file or a frame directory, as for [`read_window`](crate::video::read_window)) for streaming.
pub fn open_stream(path: &Path) -> Result<FrameStream, VideoError> {
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, &e))?;
    let source = if meta.is_dir() {
        Source::Dir {
            images: list_frame_dir(path)?,
            next: 0,
        }
    } else {
        Source::Video(Box::new(VideoDecoder::open(path, meta.len())?))
    };
    Ok(FrameStream {
        path: path.to_path_buf(),
        source,
        converter: Converter::default(),
    })
}

impl FrameStream {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames per second: the stream's average (else nominal) rate, 30 where it reports none;
    /// [`FRAME_DIR_FPS`] for a frame directory.
    pub fn fps(&self) -> f64 {
        source_fps(&self.source)
    }

    /// How many frames the clip probably has (the container's word; exact for a frame
    /// directory). For progress displays only.
    pub fn frames_hint(&self) -> Option<u64> {
        source_hint(&self.source)
    }

    /// Frames handed out (or skipped) so far: the index of the next frame.
    pub fn position(&self) -> u64 {
        match &self.source {
            Source::Video(video) => video.count,
            Source::Dir { next, .. } => *next,
        }
    }

    /// The next frame, RGB; `None` after the last.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        self.next_view(&mut |view| view.to_frame())
    }

    /// The next frame, converted to RGB and handed to `take` as a view of the converter's
    /// buffer; `None` after the last.
    fn next_view<T>(
        &mut self,
        take: &mut dyn FnMut(RgbView<'_>) -> T,
    ) -> Result<Option<T>, VideoError> {
        match &mut self.source {
            Source::Video(video) => match video.next()? {
                Some(pending) => self
                    .converter
                    .convert_view(&pending, &self.path)
                    .map(|view| Some(take(view))),
                None => Ok(None),
            },
            Source::Dir { images, next } => {
                let Some(image) = images.get(*next as usize) else {
                    return Ok(None);
                };
                let frame = load_image(image, *next)?;
                *next += 1;
                Ok(Some(take(frame.view())))
            }
        }
    }

    /// The next frame, converted to RGB and given to `take` when `convert(index)` says so (else
    /// only stepped over, as by [`FrameStream::skip_frame`]); `None` after the last. What
    /// [`FramesAhead`] runs on its thread.
    pub fn next_decoded<T>(
        &mut self,
        convert: &mut dyn FnMut(u64) -> bool,
        take: &mut dyn FnMut(RgbView<'_>) -> T,
    ) -> Result<Option<Decoded<T>>, VideoError> {
        let started = Instant::now();
        let index = self.position();
        let (position, frame) = if convert(index) {
            let mut position = None;
            let taken = self.next_view(&mut |view| {
                position = Some(Position {
                    index: view.index,
                    timestamp_s: view.timestamp_s,
                });
                take(view)
            })?;
            match (position, taken) {
                (Some(position), Some(taken)) => (position, Some(taken)),
                _ => return Ok(None),
            }
        } else {
            match self.skip_frame()? {
                Some(position) => (position, None),
                None => return Ok(None),
            }
        };
        Ok(Some(Decoded {
            position,
            frame,
            work_ms: started.elapsed().as_secs_f64() * 1e3,
        }))
    }

    /// Decode ahead on a thread of its own, at most `depth` frames (at least 1) before the
    /// caller; `convert(index)` says which frames to convert to RGB (the others are only
    /// stepped over). Memory stays that of `depth` frames.
    pub fn ahead<F>(self, depth: usize, convert: F) -> FramesAhead
    where
        F: FnMut(u64) -> bool + Send + 'static,
    {
        self.ahead_with(depth, convert, |view| view.to_frame())
    }

    /// [`FrameStream::ahead`], with `take` run on the thread on each converted frame's view:
    /// what it returns is queued instead of the frame. Work that needs less than the whole
    /// frame (the detector's small input) is then done beside the models, and the queue holds
    /// only what it made.
    pub fn ahead_with<F, G, T>(self, depth: usize, mut convert: F, mut take: G) -> FramesAhead<T>
    where
        F: FnMut(u64) -> bool + Send + 'static,
        G: FnMut(RgbView<'_>) -> T + Send + 'static,
        T: Send + 'static,
    {
        let FrameStream {
            path,
            source,
            converter,
        } = self;
        let size = converter.size;
        let (fps, frames_hint) = (source_fps(&source), source_hint(&source));
        let (sender, receiver) = sync_channel(depth.max(1));
        let thread_path = path.clone();
        let thread = std::thread::spawn(move || {
            // libswscale's contexts are not Send: the thread makes its own.
            let mut stream = FrameStream {
                path: thread_path,
                source,
                converter: Converter::expecting(size),
            };
            loop {
                let item = stream.next_decoded(&mut convert, &mut take);
                let last = !matches!(item, Ok(Some(_)));
                // A closed channel: the caller stopped reading.
                if sender.send(item).is_err() || last {
                    return;
                }
            }
        });
        FramesAhead {
            path,
            fps,
            frames_hint,
            receiver: Some(receiver),
            thread: Some(thread),
            read: 0,
            ended: false,
        }
    }

    /// Step over the next frame without converting it to RGB (a video frame is still decoded:
    /// later frames depend on it); `None` after the last.
    pub fn skip_frame(&mut self) -> Result<Option<Position>, VideoError> {
        match &mut self.source {
            Source::Video(video) => Ok(video.next()?.map(|pending| Position {
                index: pending.index,
                timestamp_s: pending.timestamp_s,
            })),
            Source::Dir { images, next } => {
                if *next as usize >= images.len() {
                    return Ok(None);
                }
                let index = *next;
                *next += 1;
                Ok(Some(Position {
                    index,
                    timestamp_s: index as f64 / FRAME_DIR_FPS,
                }))
            }
        }
    }
}

fn source_fps(source: &Source) -> f64 {
    match source {
        Source::Video(video) => video.fps,
        Source::Dir { .. } => FRAME_DIR_FPS,
    }
}

fn source_hint(source: &Source) -> Option<u64> {
    match source {
        Source::Video(video) => video.frames_hint,
        Source::Dir { images, .. } => Some(images.len() as u64),
    }
}

/// One frame as [`FrameStream::next_decoded`] gave it.
#[derive(Debug, Clone)]
pub struct Decoded<T = Frame> {
    pub position: Position,
    /// RGB (or what [`FrameStream::ahead_with`]'s `take` made of it), when it was to be
    /// converted.
    pub frame: Option<T>,
    /// Decoding (and converting) it took this long, on whichever thread did it.
    pub work_ms: f64,
}

/// A [`FrameStream`] decoding on its own thread, a bounded queue ahead of the caller
/// ([`FrameStream::ahead`]): the same frames, in the same order, and the same error at the same
/// place. Dropping it stops the thread (after at most the frame it is decoding).
pub struct FramesAhead<T = Frame> {
    path: PathBuf,
    fps: f64,
    frames_hint: Option<u64>,
    receiver: Option<Receiver<Result<Option<Decoded<T>>, VideoError>>>,
    thread: Option<JoinHandle<()>>,
    read: u64,
    /// The end, or an error, has been handed out: nothing follows.
    ended: bool,
}

impl<T> FramesAhead<T> {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// As [`FrameStream::fps`].
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// As [`FrameStream::frames_hint`].
    pub fn frames_hint(&self) -> Option<u64> {
        self.frames_hint
    }

    /// Frames handed to the caller so far: the index of the next frame.
    pub fn position(&self) -> u64 {
        self.read
    }

    /// The next frame; `None` after the last. After an error, `None`.
    pub fn next_decoded(&mut self) -> Result<Option<Decoded<T>>, VideoError> {
        if self.ended {
            return Ok(None);
        }
        let received = self.receiver.as_ref().map(Receiver::recv);
        match received {
            Some(Ok(Ok(Some(decoded)))) => {
                self.read += 1;
                Ok(Some(decoded))
            }
            Some(Ok(Ok(None))) => {
                self.stop();
                Ok(None)
            }
            Some(Ok(Err(e))) => {
                self.stop();
                Err(e)
            }
            // The thread is gone without a last word: it panicked.
            Some(Err(_)) | None => {
                self.stop();
                Err(VideoError::Corrupt {
                    path: self.path.clone(),
                    reason: format!("the decoder stopped after {} frames", self.read),
                })
            }
        }
    }

    /// Close the queue and wait for the thread (it ends at its next frame).
    pub fn stop(&mut self) {
        self.ended = true;
        drop(self.receiver.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl<T> Drop for FramesAhead<T> {
    fn drop(&mut self) {
        self.stop();
    }
}
