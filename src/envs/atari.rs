//! The 26 games of Atari 100k with the Random and Human scores of the EMERALD paper's table
//! (appendix, "Atari 100k Benchmark"), for names and human-normalised scores.

/// One game: the paper's name, ALE's ROM id, and the paper's reference scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtariGame {
    pub name: &'static str,
    pub rom: &'static str,
    pub random: f64,
    pub human: f64,
}

const fn g(name: &'static str, rom: &'static str, random: f64, human: f64) -> AtariGame {
    AtariGame {
        name,
        rom,
        random,
        human,
    }
}

pub const GAMES: [AtariGame; 26] = [
    g("Alien", "alien", 228.0, 7128.0),
    g("Amidar", "amidar", 6.0, 1720.0),
    g("Assault", "assault", 222.0, 742.0),
    g("Asterix", "asterix", 210.0, 8503.0),
    g("BankHeist", "bank_heist", 14.0, 753.0),
    g("BattleZone", "battle_zone", 2360.0, 37188.0),
    g("Boxing", "boxing", 0.0, 12.0),
    g("Breakout", "breakout", 2.0, 30.0),
    g("ChopperCommand", "chopper_command", 811.0, 7388.0),
    g("CrazyClimber", "crazy_climber", 10780.0, 35829.0),
    g("DemonAttack", "demon_attack", 152.0, 1971.0),
    g("Freeway", "freeway", 0.0, 30.0),
    g("Frostbite", "frostbite", 65.0, 4335.0),
    g("Gopher", "gopher", 258.0, 2412.0),
    g("Hero", "hero", 1027.0, 30826.0),
    g("Jamesbond", "jamesbond", 29.0, 303.0),
    g("Kangaroo", "kangaroo", 52.0, 3035.0),
    g("Krull", "krull", 1598.0, 2666.0),
    g("KungFuMaster", "kung_fu_master", 258.0, 22736.0),
    g("MsPacman", "ms_pacman", 307.0, 6952.0),
    g("Pong", "pong", -21.0, 15.0),
    g("PrivateEye", "private_eye", 25.0, 69571.0),
    g("Qbert", "qbert", 164.0, 13455.0),
    g("RoadRunner", "road_runner", 12.0, 7845.0),
    g("Seaquest", "seaquest", 68.0, 42055.0),
    g("UpNDown", "up_n_down", 533.0, 11693.0),
];

fn fold(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .map(|c| c.to_ascii_lowercase())
        .collect()
}

/// The game called `name`, ignoring case, `_`, `-` and spaces (`Breakout`, `bank_heist`,
/// `KungFuMaster`, `ms-pacman` all work).
pub fn find(name: &str) -> Option<&'static AtariGame> {
    let f = fold(name);
    GAMES.iter().find(|g| fold(g.name) == f || fold(g.rom) == f)
}

/// The accepted names, for an error message.
pub fn names() -> String {
    GAMES.iter().map(|g| g.name).collect::<Vec<_>>().join(", ")
}

impl AtariGame {
    /// (score − random) / (human − random), as a fraction (1 = human).
    pub fn human_normalized(&self, score: f64) -> f64 {
        (score - self.random) / (self.human - self.random)
    }
}
