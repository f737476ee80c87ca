//! `emerald-wgpu play`: the window. `minifb` gives a window and a framebuffer we fill on
//! the CPU — the picture is drawn by `play::screen` as RGB bytes anyway (64×64 frames scaled
//! by nearest neighbour and bitmap text), so a wgpu surface and winit's event loop would
//! add a swap chain, a render pipeline and a much larger dependency tree for the same
//! pixels; and a window that fails to open cannot take the compute device with it.
//! On Linux it speaks X11 (a Wayland desktop runs it through XWayland).

use crate::PlayArgs;
use emerald_wgpu::envs::{EnvMaker, EnvSpec};
use emerald_wgpu::play::screen::{self, Overlay};
use emerald_wgpu::play::{Mode, Session};
use emerald_wgpu::trainer::checkpoint as ck;
use emerald_wgpu::trainer::picture::Picture;
use emerald_wgpu::trainer::video::Gif;
use emerald_wgpu::{Error, Gpu, Result};
use minifb::{Key, KeyRepeat, Window, WindowOptions};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A window key's name as `play::keys` binds it.
fn key_name(k: Key) -> Option<&'static str> {
    Some(match k {
        Key::A => "a",
        Key::B => "b",
        Key::C => "c",
        Key::D => "d",
        Key::E => "e",
        Key::F => "f",
        Key::G => "g",
        Key::H => "h",
        Key::I => "i",
        Key::J => "j",
        Key::K => "k",
        Key::L => "l",
        Key::M => "m",
        Key::N => "n",
        Key::O => "o",
        Key::P => "p",
        Key::Q => "q",
        Key::R => "r",
        Key::S => "s",
        Key::T => "t",
        Key::U => "u",
        Key::V => "v",
        Key::W => "w",
        Key::X => "x",
        Key::Y => "y",
        Key::Z => "z",
        Key::Key0 => "0",
        Key::Key1 => "1",
        Key::Key2 => "2",
        Key::Key3 => "3",
        Key::Key4 => "4",
        Key::Key5 => "5",
        Key::Key6 => "6",
        Key::Key7 => "7",
        Key::Key8 => "8",
        Key::Key9 => "9",
        Key::Space => "space",
        Key::Tab => "tab",
        Key::Enter => "enter",
        Key::Period => ".",
        Key::Escape => "esc",
        _ => return None,
    })
}

/// What a step of the window does.
enum Input {
    Act(Option<usize>),
    Reset,
    Pause,
    Quit,
    Nothing,
}

/// A `--script` file: whitespace-separated key names, `key*N` for N presses; `#` comments.
fn read_script(path: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Invalid(format!("--script {}: {e}", path.display())))?;
    let mut keys = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("");
        for tok in line.split_whitespace() {
            let (k, n) = match tok.split_once('*') {
                Some((k, n)) => (
                    k,
                    n.parse::<usize>().map_err(|_| {
                        Error::Invalid(format!(
                            "--script {}: `{tok}`: the count after * must be a whole number",
                            path.display()
                        ))
                    })?,
                ),
                None => (tok, 1),
            };
            keys.extend(std::iter::repeat_n(k.to_lowercase(), n));
        }
    }
    if keys.is_empty() {
        return Err(Error::Invalid(format!(
            "--script {}: no keys in it (key names separated by spaces, e.g. `w w d space`)",
            path.display()
        )));
    }
    Ok(keys)
}

/// Says clearly when there is no display to open a window on.
fn check_display() -> Result<()> {
    let set = |v: &str| std::env::var_os(v).is_some_and(|s| !s.is_empty());
    if cfg!(target_os = "linux") && !set("DISPLAY") {
        let wayland = if set("WAYLAND_DISPLAY") {
            " (a Wayland session without XWayland: start XWayland, or set DISPLAY)"
        } else {
            ""
        };
        return Err(Error::NoDisplay(format!(
            "play needs a display and none is set: DISPLAY is empty{wayland}. On a machine \
             without a screen run it under a virtual X server, e.g. `xvfb-run -s \"-screen 0 \
             1280x1024x24\" emerald-wgpu play …` (Debian: apt install xvfb); `eval --video DIR` \
             and `dream --gif FILE` write the same pictures without a window"
        )));
    }
    Ok(())
}

/// The picture as the window's 0RGB words.
fn to_words(pic: &Picture, out: &mut Vec<u32>) {
    out.clear();
    out.extend(
        pic.pixels()
            .chunks_exact(3)
            .map(|p| (u32::from(p[0]) << 16) | (u32::from(p[1]) << 8) | u32::from(p[2])),
    );
}

pub fn run(adapter: Option<&str>, a: PlayArgs) -> Result<()> {
    if a.fps <= 0.0 || !a.fps.is_finite() {
        return Err(Error::Invalid(format!(
            "--fps {}: give a positive step rate, e.g. --fps 5",
            a.fps
        )));
    }
    let script = a.script.as_deref().map(read_script).transpose()?;
    if let Some(dir) = &a.screenshots {
        std::fs::create_dir_all(dir).map_err(|e| {
            Error::Invalid(format!(
                "--screenshots {}: cannot create it: {e}",
                dir.display()
            ))
        })?;
    }
    check_display()?;
    // The session first: a bad run directory or environment is reported before a window
    // opens.
    let (mut session, title) = match (&a.agent, &a.dream) {
        (None, None) => {
            let spec = EnvSpec::parse(a.env.as_deref().unwrap_or("crafter"))?;
            let maker = EnvMaker::new(spec, a.crafter_assets.as_deref())?;
            let length = (a.length > 0).then_some(a.length);
            let s = Session::human(&maker, a.seed, length)?;
            let t = format!("{}: you play", spec.name());
            (s, t)
        }
        (Some(dir), None) | (None, Some(dir)) => {
            if a.env.is_some() {
                return Err(Error::Invalid(
                    "--env with --agent or --dream: the run's own environment is used; drop --env"
                        .into(),
                ));
            }
            let gpu = Gpu::from_arg(adapter)?;
            let file = ck::path(dir);
            let (cfg, agent) = ck::load_agent(&gpu, &file)?;
            let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, a.crafter_assets.as_deref())?;
            let mode = if a.agent.is_some() {
                Mode::Agent { greedy: a.greedy }
            } else {
                Mode::Dream
            };
            let t = match mode {
                Mode::Dream => format!("dream of {}: you act", cfg.env),
                _ => format!("{}: the agent plays", cfg.env),
            };
            (Session::with_agent(mode, agent, cfg, &maker, a.seed)?, t)
        }
        (Some(_), Some(_)) => {
            return Err(Error::Invalid(
                "--agent and --dream: choose one (the agent plays, or you act in its dream)".into(),
            ));
        }
    };
    // Crafter's GUI (and Atari) step at a fixed rate with noop when no key is held; the
    // turn-based tasks, and every dream, take one step per key press.
    let per_key = a.step_per_key || session.mode == Mode::Dream || session.is_task();
    let per_key = per_key && !matches!(session.mode, Mode::Agent { .. });
    let pace = if script.is_some() {
        "scripted".to_string()
    } else if per_key {
        "one step per key".to_string()
    } else {
        format!("{} steps/s", a.fps)
    };
    let mut window = Window::new(
        &format!("emerald-wgpu play — {title}"),
        screen::WIDTH,
        screen::HEIGHT,
        WindowOptions::default(),
    )
    .map_err(|e| {
        Error::NoDisplay(format!(
            "play: cannot open a window: {e}. Is an X server running on DISPLAY={}? \
             (headless: xvfb-run emerald-wgpu play …)",
            std::env::var("DISPLAY").unwrap_or_default()
        ))
    })?;
    window.set_target_fps(60);
    let mut record = match &a.record {
        Some(p) => Some(Gif::create(
            p,
            screen::WIDTH,
            screen::HEIGHT,
            (100.0 / a.fps).round().clamp(2.0, 500.0) as u16,
        )?),
        None => None,
    };
    let mut paused = false;
    let mut words = Vec::with_capacity(screen::WIDTH * screen::HEIGHT);
    let period = Duration::from_secs_f64(1.0 / a.fps);
    let mut next_step = Instant::now() + period;
    let mut script_pos = 0usize;
    let mut shots = 0usize;
    let mut dirty = true;
    eprintln!(
        "play: {title} — {pace}; esc quits{}",
        if a.record.is_some() {
            ", recording"
        } else {
            ""
        }
    );
    while window.is_open() {
        let input = match &script {
            Some(keys) => match keys.get(script_pos) {
                None => Input::Quit,
                Some(k) => {
                    script_pos += 1;
                    match (k.as_str(), session.mode) {
                        ("esc", _) => Input::Quit,
                        ("enter", _) => Input::Reset,
                        (_, Mode::Agent { .. }) => Input::Act(None),
                        (k, _) => match emerald_wgpu::play::keys::action_of(&session.bindings, k) {
                            Some(act) => Input::Act(Some(act)),
                            None => {
                                return Err(Error::Invalid(format!(
                                    "--script: `{k}` is not a key of {} (its keys: {}, enter, esc)",
                                    session.env_name(),
                                    session
                                        .bindings
                                        .iter()
                                        .map(|b| b.key)
                                        .collect::<Vec<_>>()
                                        .join(" ")
                                )));
                            }
                        },
                    }
                }
            },
            None => live_input(&window, &session, per_key, paused, &mut next_step, period),
        };
        let stepped = match input {
            Input::Quit => break,
            Input::Pause => {
                paused = !paused;
                dirty = true;
                false
            }
            Input::Reset => {
                session.reset()?;
                true
            }
            Input::Act(action) => {
                session.step(action)?;
                true
            }
            Input::Nothing => false,
        };
        if stepped || dirty {
            let pic = screen::draw(
                &session,
                &Overlay {
                    title: &title,
                    paused,
                    pace: &pace,
                },
            );
            to_words(&pic, &mut words);
            if let Some(g) = record.as_mut()
                && (stepped || g.is_empty())
            {
                g.push(&pic)?;
            }
            dirty = false;
            window
                .update_with_buffer(&words, screen::WIDTH, screen::HEIGHT)
                .map_err(|e| Error::Invalid(format!("play: the window: {e}")))?;
            if let Some(dir) = &a.screenshots {
                let path = dir.join(format!("shot-{shots:04}.png"));
                capture::window_png(&window, &path)?;
                shots += 1;
            }
        } else {
            window.update();
        }
    }
    if let Some(g) = record {
        let n = g.len();
        let p: PathBuf = g.finish()?;
        eprintln!("play: recorded {n} frames into {}", p.display());
    }
    if let Some(dir) = &a.screenshots {
        eprintln!("play: {shots} screenshots in {}", dir.display());
    }
    Ok(())
}

/// A person's input this frame: a key press, or a step due at the fixed rate.
fn live_input(
    window: &Window,
    session: &Session,
    per_key: bool,
    paused: bool,
    next_step: &mut Instant,
    period: Duration,
) -> Input {
    let pressed: Vec<&str> = window
        .get_keys_pressed(KeyRepeat::No)
        .into_iter()
        .filter_map(key_name)
        .collect();
    if pressed.contains(&"esc") {
        return Input::Quit;
    }
    if pressed.contains(&"enter") {
        return Input::Reset;
    }
    let due = || Instant::now() >= *next_step;
    match session.mode {
        Mode::Agent { .. } => {
            if pressed.contains(&"space") {
                return Input::Pause;
            }
            if paused {
                return match pressed.contains(&".") {
                    true => Input::Act(None),
                    false => Input::Nothing,
                };
            }
            if due() {
                *next_step = Instant::now() + period;
                return Input::Act(None);
            }
            Input::Nothing
        }
        _ if per_key => pressed
            .iter()
            .find_map(|k| emerald_wgpu::play::keys::action_of(&session.bindings, k))
            .map_or(Input::Nothing, |a| Input::Act(Some(a))),
        _ => {
            if !due() {
                return Input::Nothing;
            }
            *next_step = Instant::now() + period;
            // The key pressed since the last step, else the one held, else noop.
            let held: Vec<&str> = window.get_keys().into_iter().filter_map(key_name).collect();
            let action = pressed
                .iter()
                .chain(held.iter())
                .find_map(|k| emerald_wgpu::play::keys::action_of(&session.bindings, k));
            Input::Act(action)
        }
    }
}

/// Reads the window's content back from the X server (what is on the screen, not the
/// buffer handed to it), for `--screenshots`.
#[cfg(target_os = "linux")]
mod capture {
    use emerald_wgpu::{Error, Result};
    use minifb::Window;
    use std::path::Path;
    use x11_dl::xlib;

    pub fn window_png(window: &Window, path: &Path) -> Result<()> {
        let err = |m: &str| Error::Invalid(format!("--screenshots: {m}"));
        let x = xlib::Xlib::open().map_err(|e| err(&format!("cannot load libX11: {e}")))?;
        let win = window.get_window_handle() as xlib::Window;
        let (w, h) = (super::screen::WIDTH, super::screen::HEIGHT);
        // SAFETY: a display opened here and closed below; the image is read within its
        // bounds and destroyed through its own function table.
        let grab = |dpy: *mut xlib::Display| -> Option<Vec<u8>> {
            unsafe {
                let img = (x.XGetImage)(dpy, win, 0, 0, w as u32, h as u32, !0, xlib::ZPixmap);
                if img.is_null() {
                    return None;
                }
                let get = (*img).funcs.get_pixel?;
                let (rm, gm, bm) = ((*img).red_mask, (*img).green_mask, (*img).blue_mask);
                let shift = |m: std::os::raw::c_ulong| m.trailing_zeros();
                let mut rgb = Vec::with_capacity(w * h * 3);
                for yy in 0..h as i32 {
                    for xx in 0..w as i32 {
                        let p = get(img, xx, yy);
                        rgb.push(((p & rm) >> shift(rm)) as u8);
                        rgb.push(((p & gm) >> shift(gm)) as u8);
                        rgb.push(((p & bm) >> shift(bm)) as u8);
                    }
                }
                if let Some(destroy) = (*img).funcs.destroy_image {
                    destroy(img);
                }
                Some(rgb)
            }
        };
        // SAFETY: XOpenDisplay with the environment's DISPLAY; checked for null.
        let dpy = unsafe { (x.XOpenDisplay)(std::ptr::null()) };
        if dpy.is_null() {
            return Err(err("cannot open the display to read the window back"));
        }
        // The window's server may not have drawn the last update yet (it came on
        // another connection): read until two reads agree.
        let mut last: Option<Vec<u8>> = None;
        let mut shot = None;
        for _ in 0..20 {
            std::thread::sleep(std::time::Duration::from_millis(25));
            // SAFETY: the display is open.
            unsafe { (x.XSync)(dpy, 0) };
            let now = grab(dpy);
            if now.is_some() && now == last {
                shot = now;
                break;
            }
            last = now;
        }
        // SAFETY: opened above.
        unsafe { (x.XCloseDisplay)(dpy) };
        let rgb = shot.ok_or_else(|| err("the window could not be read back"))?;
        let mut pic = emerald_wgpu::trainer::picture::Picture::new(w, h, [0, 0, 0]);
        pic.blit(0, 0, w, h, &rgb);
        pic.save_png(path)
    }
}

#[cfg(not(target_os = "linux"))]
mod capture {
    use emerald_wgpu::{Error, Result};
    use minifb::Window;
    use std::path::Path;

    pub fn window_png(_: &Window, _: &Path) -> Result<()> {
        Err(Error::Invalid(
            "--screenshots reads the window back from X11 and is only on Linux".into(),
        ))
    }
}
