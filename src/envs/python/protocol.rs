//! The pipe protocol between the driver and `tools/env_worker.py` (version 1; the worker's
//! docstring is the normative description). Every message is a frame: u32 body length,
//! then the body, whose first byte is its tag; numbers are little-endian.
//!
//! Decoding checks every length against the worker's hello, so a reply that is short, long,
//! of the wrong tag or of another protocol version is an error naming what was wrong, never
//! a misread observation.

/// The protocol version this driver speaks.
pub const VERSION: u16 = 1;

/// Largest frame body accepted (a 64×64×3 reply is ~12 KiB; this bounds a garbage length).
pub const MAX_BODY: usize = 16 << 20;

/// What kind of game a worker runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Crafter,
    Atari,
}

/// The worker's first message: what it serves.
#[derive(Debug, Clone, PartialEq)]
pub struct Hello {
    pub version: u16,
    /// (height, width, channels).
    pub shape: [usize; 3],
    pub kind: Kind,
    pub actions: Vec<String>,
    pub achievements: Vec<String>,
    pub inventory: Vec<String>,
}

impl Hello {
    pub fn obs_len(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A step's or reset's `info` block, in the worker's name order.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    pub achievements: Vec<u32>,
    pub inventory: Vec<i32>,
    pub pos: (i32, i32),
    /// −1 when the game has no lives.
    pub lives: i32,
    /// Raw score of the episode so far.
    pub score: f64,
    /// Frames of the episode so far (emulator frames for Atari).
    pub frames: u32,
}

/// A worker's reply to a request.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Reset {
        obs: Vec<u8>,
        info: Info,
    },
    Step {
        reward: f64,
        done: bool,
        /// The episode ended by death or game over (not by the time limit).
        terminal: bool,
        obs: Vec<u8>,
        info: Info,
    },
    /// The worker refused the request (and goes on).
    Error(String),
}

/// Frames a body: u32 length + body.
pub fn frame(body: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(4 + body.len());
    v.extend_from_slice(&(body.len() as u32).to_le_bytes());
    v.extend_from_slice(body);
    v
}

pub fn reset_request(seed: Option<u64>) -> Vec<u8> {
    let mut b = vec![b'R', u8::from(seed.is_some())];
    b.extend_from_slice(&seed.unwrap_or(0).to_le_bytes());
    b
}

pub fn step_request(action: u32) -> Vec<u8> {
    let mut b = vec![b'S'];
    b.extend_from_slice(&action.to_le_bytes());
    b
}

pub fn close_request() -> Vec<u8> {
    vec![b'Q']
}

/// Reads fields off a body, naming the field that ran short.
struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], String> {
        if self.b.len() - self.at < n {
            return Err(format!(
                "{} reply ends inside `{field}` ({} bytes, {} more needed)",
                self.what,
                self.b.len(),
                n - (self.b.len() - self.at)
            ));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self, f: &str) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, f)?);
        Ok(a)
    }
    fn u8(&mut self, f: &str) -> Result<u8, String> {
        Ok(self.arr::<1>(f)?[0])
    }
    fn u16(&mut self, f: &str) -> Result<u16, String> {
        self.arr(f).map(u16::from_le_bytes)
    }
    fn u32(&mut self, f: &str) -> Result<u32, String> {
        self.arr(f).map(u32::from_le_bytes)
    }
    fn i32(&mut self, f: &str) -> Result<i32, String> {
        self.arr(f).map(i32::from_le_bytes)
    }
    fn f64(&mut self, f: &str) -> Result<f64, String> {
        self.arr(f).map(f64::from_le_bytes)
    }
    fn names(&mut self, f: &str) -> Result<Vec<String>, String> {
        let n = self.u16(f)? as usize;
        (0..n)
            .map(|_| {
                let len = self.u16(f)? as usize;
                String::from_utf8(self.take(len, f)?.to_vec())
                    .map_err(|_| format!("{} reply: `{f}` is not UTF-8", self.what))
            })
            .collect()
    }
    fn end(&self) -> Result<(), String> {
        if self.at != self.b.len() {
            return Err(format!(
                "{} reply has {} bytes after its last field (expected {} in all)",
                self.what,
                self.b.len() - self.at,
                self.at
            ));
        }
        Ok(())
    }
}

/// Decodes the hello; the version must be ours and the shape non-empty.
pub fn decode_hello(body: &[u8]) -> Result<Hello, String> {
    let mut c = Cursor {
        b: body,
        at: 0,
        what: "hello",
    };
    let tag = c.u8("tag")?;
    if tag != b'H' {
        return Err(format!(
            "expected the hello (tag `H`) first, got tag {tag:#04x} ({} bytes); is the worker program the one of this emerald-wgpu version?",
            body.len()
        ));
    }
    let version = c.u16("version")?;
    if version != VERSION {
        return Err(format!(
            "the worker speaks protocol version {version}, this driver {VERSION}"
        ));
    }
    let shape = [
        c.u16("height")? as usize,
        c.u16("width")? as usize,
        c.u16("channels")? as usize,
    ];
    let num_actions = c.u16("num_actions")? as usize;
    let kind = match c.u8("kind")? {
        0 => Kind::Crafter,
        1 => Kind::Atari,
        k => return Err(format!("hello: unknown game kind {k}")),
    };
    let actions = c.names("action names")?;
    let achievements = c.names("achievement names")?;
    let inventory = c.names("inventory names")?;
    c.end()?;
    if shape.contains(&0) || num_actions == 0 || actions.len() != num_actions {
        return Err(format!(
            "hello: shape {shape:?} with {num_actions} actions ({} names) is not a usable environment",
            actions.len()
        ));
    }
    Ok(Hello {
        version,
        shape,
        kind,
        actions,
        achievements,
        inventory,
    })
}

fn decode_info(c: &mut Cursor, h: &Hello) -> Result<Info, String> {
    let achievements = (0..h.achievements.len())
        .map(|_| c.u32("achievements"))
        .collect::<Result<_, _>>()?;
    let inventory = (0..h.inventory.len())
        .map(|_| c.i32("inventory"))
        .collect::<Result<_, _>>()?;
    Ok(Info {
        achievements,
        inventory,
        pos: (c.i32("x")?, c.i32("y")?),
        lives: c.i32("lives")?,
        score: c.f64("score")?,
        frames: c.u32("frames")?,
    })
}

/// Decodes a reply to a reset (`expect_step` false) or a step.
pub fn decode_reply(body: &[u8], h: &Hello, expect_step: bool) -> Result<Reply, String> {
    let what = if expect_step { "step" } else { "reset" };
    let mut c = Cursor {
        b: body,
        at: 0,
        what,
    };
    let tag = c.u8("tag")?;
    let reply = match (tag, expect_step) {
        (b'E', _) => {
            return Ok(Reply::Error(
                String::from_utf8_lossy(&body[1..]).into_owned(),
            ));
        }
        (b'O', false) => {
            let obs = c.take(h.obs_len(), "observation")?.to_vec();
            Reply::Reset {
                obs,
                info: decode_info(&mut c, h)?,
            }
        }
        (b'T', true) => {
            let reward = c.f64("reward")?;
            let done = c.u8("done")?;
            let terminal = c.u8("terminal")?;
            if done > 1 || terminal > 1 || (terminal == 1 && done == 0) {
                return Err(format!(
                    "step reply: done {done}, terminal {terminal} are not flags that fit together"
                ));
            }
            let obs = c.take(h.obs_len(), "observation")?.to_vec();
            Reply::Step {
                reward,
                done: done == 1,
                terminal: terminal == 1,
                obs,
                info: decode_info(&mut c, h)?,
            }
        }
        _ => {
            return Err(format!(
                "{what} reply has tag {tag:#04x} ({:?}); expected `{}` or `E`",
                tag as char,
                if expect_step { 'T' } else { 'O' }
            ));
        }
    };
    c.end()?;
    if let Reply::Step { reward, .. } = &reply
        && !reward.is_finite()
    {
        return Err(format!("step reply: reward {reward} is not finite"));
    }
    Ok(reply)
}

fn put_names(b: &mut Vec<u8>, names: &[String]) {
    b.extend_from_slice(&(names.len() as u16).to_le_bytes());
    for n in names {
        b.extend_from_slice(&(n.len() as u16).to_le_bytes());
        b.extend_from_slice(n.as_bytes());
    }
}

/// The worker side of the hello (for tests and fake workers).
pub fn encode_hello(h: &Hello) -> Vec<u8> {
    let mut b = vec![b'H'];
    for v in [
        h.version,
        h.shape[0] as u16,
        h.shape[1] as u16,
        h.shape[2] as u16,
        h.actions.len() as u16,
    ] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.push(match h.kind {
        Kind::Crafter => 0,
        Kind::Atari => 1,
    });
    put_names(&mut b, &h.actions);
    put_names(&mut b, &h.achievements);
    put_names(&mut b, &h.inventory);
    b
}

/// The worker side of a reply (for tests and fake workers).
pub fn encode_reply(r: &Reply) -> Vec<u8> {
    let info = |b: &mut Vec<u8>, i: &Info| {
        for a in &i.achievements {
            b.extend_from_slice(&a.to_le_bytes());
        }
        for v in &i.inventory {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in [i.pos.0, i.pos.1, i.lives] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&i.score.to_le_bytes());
        b.extend_from_slice(&i.frames.to_le_bytes());
    };
    match r {
        Reply::Error(m) => {
            let mut b = vec![b'E'];
            b.extend_from_slice(m.as_bytes());
            b
        }
        Reply::Reset { obs, info: i } => {
            let mut b = vec![b'O'];
            b.extend_from_slice(obs);
            info(&mut b, i);
            b
        }
        Reply::Step {
            reward,
            done,
            terminal,
            obs,
            info: i,
        } => {
            let mut b = vec![b'T'];
            b.extend_from_slice(&reward.to_le_bytes());
            b.push(u8::from(*done));
            b.push(u8::from(*terminal));
            b.extend_from_slice(obs);
            info(&mut b, i);
            b
        }
    }
}
