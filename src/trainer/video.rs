//! Animations as GIFs: an episode of the agent (`eval --video`), real against imagined
//! frames (`dream --gif`), and what `play --record` shows. Frames are quantised to a
//! 256-colour palette per frame (the `gif` crate's NeuQuant); a 64×64 observation scaled
//! ×4 loses little at that depth.

use super::picture::{Anchor, Picture, Rgb, TextSize};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Side of an observation (the envs render 64×64 RGB).
pub const SIDE: usize = 64;
/// Bytes of one observation.
pub const FRAME_BYTES: usize = SIDE * SIDE * 3;

const INK: Rgb = [230, 230, 230];
const BACK: Rgb = [24, 24, 28];
const GREEN: Rgb = [40, 170, 70];
const RED: Rgb = [200, 50, 50];

/// A GIF written as its frames come (an episode can be thousands of frames): encoded into a
/// temporary file beside the target, renamed into place by `finish`, so a reader never sees
/// half a file and an interrupted recording leaves none.
pub struct Gif {
    w: usize,
    h: usize,
    /// Hundredths of a second per frame.
    delay_cs: u16,
    frames: usize,
    path: PathBuf,
    tmp: PathBuf,
    enc: Option<gif::Encoder<std::io::BufWriter<std::fs::File>>>,
}

impl Gif {
    /// Starts `path`, `w`×`h` pixels, `delay_cs` hundredths of a second a frame, looping.
    pub fn create(path: &Path, w: usize, h: usize, delay_cs: u16) -> Result<Gif> {
        let tmp = crate::files::temporary_beside(path);
        let what = |e: &dyn std::fmt::Display| {
            Error::Invalid(format!("writing the GIF {}: {e}", path.display()))
        };
        let (gw, gh) = (
            u16::try_from(w).map_err(|e| what(&e))?,
            u16::try_from(h).map_err(|e| what(&e))?,
        );
        let file = std::fs::File::create(&tmp).map_err(|e| what(&e))?;
        let mut enc =
            gif::Encoder::new(std::io::BufWriter::new(file), gw, gh, &[]).map_err(|e| what(&e))?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| what(&e))?;
        Ok(Gif {
            w,
            h,
            delay_cs,
            frames: 0,
            path: path.to_path_buf(),
            tmp,
            enc: Some(enc),
        })
    }

    /// Frames written so far.
    pub fn len(&self) -> usize {
        self.frames
    }

    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    fn err(&self, e: &dyn std::fmt::Display) -> Error {
        Error::Invalid(format!("writing the GIF {}: {e}", self.path.display()))
    }

    /// Appends a picture of the GIF's size.
    pub fn push(&mut self, pic: &Picture) -> Result<()> {
        if (pic.w, pic.h) != (self.w, self.h) {
            return Err(Error::Invalid(format!(
                "gif: a {}×{} frame in a {}×{} animation",
                pic.w, pic.h, self.w, self.h
            )));
        }
        // Speed 10 of 1..=30: NeuQuant's default trade of time against palette.
        let mut f = gif::Frame::from_rgb_speed(self.w as u16, self.h as u16, pic.pixels(), 10);
        f.delay = self.delay_cs;
        let r = match self.enc.as_mut() {
            Some(enc) => enc.write_frame(&f).map_err(|e| e.to_string()),
            None => Err("already finished".to_string()),
        };
        r.map_err(|e| self.err(&e))?;
        self.frames += 1;
        Ok(())
    }

    /// Ends the file (synced) and renames it into place; refuses an empty animation.
    pub fn finish(mut self) -> Result<PathBuf> {
        if self.frames == 0 {
            return Err(Error::Invalid(format!(
                "gif {}: no frames to write",
                self.path.display()
            )));
        }
        let enc = self
            .enc
            .take()
            .ok_or_else(|| self.err(&"already finished"))?;
        let done = (|| -> std::io::Result<()> {
            let file = enc
                .into_inner()
                .map_err(std::io::Error::other)?
                .into_inner()
                .map_err(|e| e.into_error())?;
            file.sync_all()?;
            std::fs::rename(&self.tmp, &self.path)
        })();
        done.map_err(|e| self.err(&e))?;
        Ok(self.path.clone())
    }
}

impl Drop for Gif {
    /// An unfinished recording leaves no file behind.
    fn drop(&mut self) {
        if self.enc.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Scale of an observation in the episode GIFs (64 → 256 pixels).
pub const EPISODE_SCALE: usize = 4;
/// Height of the caption strip under the frame.
const CAPTION: usize = 28;

/// One frame of an episode GIF: the observation scaled ×4, under it the step, the reward
/// received on the step that led here and the return so far; a reward is marked by a
/// coloured caption and frame border (green for positive, red for negative).
pub fn episode_frame(obs: &[u8], step: u64, reward: f64, ret: f64) -> Picture {
    let side = SIDE * EPISODE_SCALE;
    let mark = if reward > 0.0 {
        Some(GREEN)
    } else if reward < 0.0 {
        Some(RED)
    } else {
        None
    };
    let mut pic = Picture::new(side + 8, side + 8 + CAPTION, mark.unwrap_or(BACK));
    pic.rect(
        0,
        (side + 8) as i64,
        (side + 8) as u32,
        CAPTION as u32,
        BACK,
    );
    pic.blit_scaled(4, 4, SIDE, SIDE, obs, EPISODE_SCALE);
    if let Some(c) = mark {
        pic.rect(0, (side + 8) as i64, (side + 8) as u32, CAPTION as u32, c);
    }
    let reward_text = if reward == 0.0 {
        "reward 0".to_string()
    } else {
        format!("reward {reward:+.2}")
    };
    pic.text(
        6,
        (side + 15) as i64,
        &format!("t {step}   {reward_text}   return {ret:.2}"),
        INK,
        Anchor::Left,
        TextSize::Small,
    );
    pic
}

/// The size `episode_frame` draws.
pub fn episode_frame_size() -> (usize, usize) {
    let side = SIDE * EPISODE_SCALE;
    (side + 8, side + 8 + CAPTION)
}

/// Where `eval --video DIR` writes episode `i`.
pub fn episode_path(dir: &Path, i: usize) -> PathBuf {
    dir.join(format!("episode-{i:03}.gif"))
}

/// Scale of each frame in the dream GIF.
pub const DREAM_SCALE: usize = 3;

/// One frame of the dream GIF: the real frame (left) beside the model's (right: its
/// reconstruction while it observes, its imagination after the hand-over), labelled.
pub fn dream_frame(real: &[u8], model: &[u8], t: usize, context: usize) -> Picture {
    let side = SIDE * DREAM_SCALE;
    let (w, h) = dream_frame_size();
    let imagined = t >= context;
    let mut pic = Picture::new(w, h, BACK);
    pic.blit_scaled(4, 20, SIDE, SIDE, real, DREAM_SCALE);
    pic.blit_scaled(side + 12, 20, SIDE, SIDE, model, DREAM_SCALE);
    pic.text(4, 5, "real", INK, Anchor::Left, TextSize::Small);
    let label = if imagined {
        "imagined (open loop)"
    } else {
        "reconstructed"
    };
    let colour = if imagined { [240, 110, 110] } else { INK };
    pic.text(
        (side + 12) as i64,
        5,
        label,
        colour,
        Anchor::Left,
        TextSize::Small,
    );
    if imagined {
        pic.rect((side + 12) as i64, (side + 22) as i64, side as u32, 3, RED);
    }
    pic.text(
        4,
        (side + 28) as i64,
        &format!("t {t}   (observed up to t {})", context.saturating_sub(1)),
        INK,
        Anchor::Left,
        TextSize::Small,
    );
    pic
}

/// The size `dream_frame` draws.
pub fn dream_frame_size() -> (usize, usize) {
    let side = SIDE * DREAM_SCALE;
    (2 * side + 16, side + 44)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A written GIF decodes to its frame count and size, with the delay it was given.
    #[test]
    fn gif_round_trip() {
        let dir = std::env::temp_dir().join(format!("emerald-gif-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (w, h) = episode_frame_size();
        let path = dir.join("e.gif");
        let mut g = Gif::create(&path, w, h, 10).expect("create");
        let mut obs = vec![0u8; FRAME_BYTES];
        for t in 0..5u64 {
            obs.iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v = ((i as u64 * 7 + t * 40) % 251) as u8);
            let r = [0.0, 1.0, 0.0, -1.0, 0.0][t as usize];
            g.push(&episode_frame(&obs, t, r, t as f64)).expect("push");
        }
        assert!(!path.exists(), "nothing in place before finish");
        // A frame of another size is refused, not drawn.
        assert!(g.push(&Picture::new(3, 3, BACK)).is_err());
        assert_eq!(g.finish().expect("finish"), path);
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut d = opts
            .read_info(std::fs::File::open(&path).expect("open"))
            .expect("decode");
        let mut n = 0;
        while let Some(f) = d.read_next_frame().expect("frame") {
            assert_eq!((f.width as usize, f.height as usize), (w, h));
            assert_eq!(f.delay, 10);
            n += 1;
        }
        assert_eq!(n, 5);
        // An empty animation is an error; a dropped one leaves no file, temporary or not.
        let none = dir.join("none.gif");
        assert!(Gif::create(&none, 2, 2, 1).expect("c").finish().is_err());
        drop(Gif::create(&none, 2, 2, 1).expect("c"));
        let left: Vec<_> = std::fs::read_dir(&dir)
            .expect("ls")
            .map(|e| e.expect("e").file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("e.gif")]);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The observation is scaled by nearest neighbour: every 4×4 block is its pixel.
    #[test]
    fn episode_frame_scales_by_nearest_neighbour() {
        let obs: Vec<u8> = (0..FRAME_BYTES).map(|i| (i % 256) as u8).collect();
        let pic = episode_frame(&obs, 0, 0.0, 0.0);
        let px = pic.pixels();
        for (y, x) in [(0, 0), (5, 9), (63, 63), (31, 2)] {
            for dy in 0..EPISODE_SCALE {
                for dx in 0..EPISODE_SCALE {
                    let (py, pxx) = (4 + y * EPISODE_SCALE + dy, 4 + x * EPISODE_SCALE + dx);
                    let d = (py * pic.w + pxx) * 3;
                    let s = (y * SIDE + x) * 3;
                    assert_eq!(&px[d..d + 3], &obs[s..s + 3], "({y}, {x})");
                }
            }
        }
    }
}
