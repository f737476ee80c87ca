//! Crafter's tables (`crafter/data.yaml` of crafter 1.8.3; spec crafter.md §1.1).

/// Material ids as in `world._mat_map` and `info["semantic"]` (0 = none).
pub mod mat {
    pub const NONE: u8 = 0;
    pub const WATER: u8 = 1;
    pub const GRASS: u8 = 2;
    pub const STONE: u8 = 3;
    pub const PATH: u8 = 4;
    pub const SAND: u8 = 5;
    pub const TREE: u8 = 6;
    pub const LAVA: u8 = 7;
    pub const COAL: u8 = 8;
    pub const IRON: u8 = 9;
    pub const DIAMOND: u8 = 10;
    pub const TABLE: u8 = 11;
    pub const FURNACE: u8 = 12;
}

/// Texture names of materials by id (id 0 draws `unknown`).
pub const MATERIAL_NAMES: [&str; 13] = [
    "unknown", "water", "grass", "stone", "path", "sand", "tree", "lava", "coal", "iron",
    "diamond", "table", "furnace",
];

/// Semantic ids of objects (after the 13 material ids).
pub mod sem {
    pub const PLAYER: u8 = 13;
    pub const COW: u8 = 14;
    pub const ZOMBIE: u8 = 15;
    pub const SKELETON: u8 = 16;
    pub const ARROW: u8 = 17;
    pub const PLANT: u8 = 18;
}

pub const ACTIONS: [&str; 17] = [
    "noop",
    "move_left",
    "move_right",
    "move_up",
    "move_down",
    "do",
    "sleep",
    "place_stone",
    "place_table",
    "place_furnace",
    "place_plant",
    "make_wood_pickaxe",
    "make_stone_pickaxe",
    "make_iron_pickaxe",
    "make_wood_sword",
    "make_stone_sword",
    "make_iron_sword",
];
pub const NUM_ACTIONS: usize = 17;

/// Inventory slots in data.yaml order (the order of `info["inventory"]` and of drawing).
pub mod item {
    pub const HEALTH: usize = 0;
    pub const FOOD: usize = 1;
    pub const DRINK: usize = 2;
    pub const ENERGY: usize = 3;
    pub const SAPLING: usize = 4;
    pub const WOOD: usize = 5;
    pub const STONE: usize = 6;
    pub const COAL: usize = 7;
    pub const IRON: usize = 8;
    pub const DIAMOND: usize = 9;
    pub const WOOD_PICKAXE: usize = 10;
    pub const STONE_PICKAXE: usize = 11;
    pub const IRON_PICKAXE: usize = 12;
    pub const WOOD_SWORD: usize = 13;
    pub const STONE_SWORD: usize = 14;
    pub const IRON_SWORD: usize = 15;
}
pub const ITEM_NAMES: [&str; 16] = [
    "health",
    "food",
    "drink",
    "energy",
    "sapling",
    "wood",
    "stone",
    "coal",
    "iron",
    "diamond",
    "wood_pickaxe",
    "stone_pickaxe",
    "iron_pickaxe",
    "wood_sword",
    "stone_sword",
    "iron_sword",
];
pub const NUM_ITEMS: usize = 16;
pub const ITEM_MAX: i32 = 9;
pub const INITIAL_INVENTORY: [i32; 16] = [9, 9, 9, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];

/// Achievements in data.yaml order (the order of `info["achievements"]`).
pub mod ach {
    pub const COLLECT_COAL: usize = 0;
    pub const COLLECT_DIAMOND: usize = 1;
    pub const COLLECT_DRINK: usize = 2;
    pub const COLLECT_IRON: usize = 3;
    pub const COLLECT_SAPLING: usize = 4;
    pub const COLLECT_STONE: usize = 5;
    pub const COLLECT_WOOD: usize = 6;
    pub const DEFEAT_SKELETON: usize = 7;
    pub const DEFEAT_ZOMBIE: usize = 8;
    pub const EAT_COW: usize = 9;
    pub const EAT_PLANT: usize = 10;
    pub const MAKE_IRON_PICKAXE: usize = 11;
    pub const MAKE_IRON_SWORD: usize = 12;
    pub const MAKE_STONE_PICKAXE: usize = 13;
    pub const MAKE_STONE_SWORD: usize = 14;
    pub const MAKE_WOOD_PICKAXE: usize = 15;
    pub const MAKE_WOOD_SWORD: usize = 16;
    pub const PLACE_FURNACE: usize = 17;
    pub const PLACE_PLANT: usize = 18;
    pub const PLACE_STONE: usize = 19;
    pub const PLACE_TABLE: usize = 20;
    pub const WAKE_UP: usize = 21;
}
pub const ACHIEVEMENT_NAMES: [&str; 22] = [
    "collect_coal",
    "collect_diamond",
    "collect_drink",
    "collect_iron",
    "collect_sapling",
    "collect_stone",
    "collect_wood",
    "defeat_skeleton",
    "defeat_zombie",
    "eat_cow",
    "eat_plant",
    "make_iron_pickaxe",
    "make_iron_sword",
    "make_stone_pickaxe",
    "make_stone_sword",
    "make_wood_pickaxe",
    "make_wood_sword",
    "place_furnace",
    "place_plant",
    "place_stone",
    "place_table",
    "wake_up",
];
pub const NUM_ACHIEVEMENTS: usize = 22;

/// `collect` of data.yaml: (material, required (item, count), received item, achievement,
/// leaves, probability).
pub struct Collect {
    pub material: u8,
    pub require: Option<(usize, i32)>,
    pub receive: usize,
    pub achievement: usize,
    pub leaves: u8,
    pub probability: f64,
}

pub const COLLECT: [Collect; 7] = [
    Collect {
        material: mat::TREE,
        require: None,
        receive: item::WOOD,
        achievement: ach::COLLECT_WOOD,
        leaves: mat::GRASS,
        probability: 1.0,
    },
    Collect {
        material: mat::STONE,
        require: Some((item::WOOD_PICKAXE, 1)),
        receive: item::STONE,
        achievement: ach::COLLECT_STONE,
        leaves: mat::PATH,
        probability: 1.0,
    },
    Collect {
        material: mat::COAL,
        require: Some((item::WOOD_PICKAXE, 1)),
        receive: item::COAL,
        achievement: ach::COLLECT_COAL,
        leaves: mat::PATH,
        probability: 1.0,
    },
    Collect {
        material: mat::IRON,
        require: Some((item::STONE_PICKAXE, 1)),
        receive: item::IRON,
        achievement: ach::COLLECT_IRON,
        leaves: mat::PATH,
        probability: 1.0,
    },
    Collect {
        material: mat::DIAMOND,
        require: Some((item::IRON_PICKAXE, 1)),
        receive: item::DIAMOND,
        achievement: ach::COLLECT_DIAMOND,
        leaves: mat::PATH,
        probability: 1.0,
    },
    Collect {
        material: mat::WATER,
        require: None,
        receive: item::DRINK,
        achievement: ach::COLLECT_DRINK,
        leaves: mat::WATER,
        probability: 1.0,
    },
    Collect {
        material: mat::GRASS,
        require: None,
        receive: item::SAPLING,
        achievement: ach::COLLECT_SAPLING,
        leaves: mat::GRASS,
        probability: 0.1,
    },
];

/// `make` of data.yaml: (uses, needs a table, needs a furnace, gives item, achievement).
pub struct Make {
    pub uses: &'static [(usize, i32)],
    pub furnace: bool,
    pub gives: usize,
    pub achievement: usize,
}

pub const MAKE_WOOD_PICKAXE: Make = Make {
    uses: &[(item::WOOD, 1)],
    furnace: false,
    gives: item::WOOD_PICKAXE,
    achievement: ach::MAKE_WOOD_PICKAXE,
};
pub const MAKE_STONE_PICKAXE: Make = Make {
    uses: &[(item::WOOD, 1), (item::STONE, 1)],
    furnace: false,
    gives: item::STONE_PICKAXE,
    achievement: ach::MAKE_STONE_PICKAXE,
};
pub const MAKE_IRON_PICKAXE: Make = Make {
    uses: &[(item::WOOD, 1), (item::COAL, 1), (item::IRON, 1)],
    furnace: true,
    gives: item::IRON_PICKAXE,
    achievement: ach::MAKE_IRON_PICKAXE,
};
pub const MAKE_WOOD_SWORD: Make = Make {
    uses: &[(item::WOOD, 1)],
    furnace: false,
    gives: item::WOOD_SWORD,
    achievement: ach::MAKE_WOOD_SWORD,
};
pub const MAKE_STONE_SWORD: Make = Make {
    uses: &[(item::WOOD, 1), (item::STONE, 1)],
    furnace: false,
    gives: item::STONE_SWORD,
    achievement: ach::MAKE_STONE_SWORD,
};
pub const MAKE_IRON_SWORD: Make = Make {
    uses: &[(item::WOOD, 1), (item::COAL, 1), (item::IRON, 1)],
    furnace: true,
    gives: item::IRON_SWORD,
    achievement: ach::MAKE_IRON_SWORD,
};

/// Walkable for creatures (and the player, who may also step on lava).
pub fn walkable(m: u8) -> bool {
    matches!(m, mat::GRASS | mat::PATH | mat::SAND)
}

/// Cells an arrow flies through.
pub fn arrow_passes(m: u8) -> bool {
    matches!(
        m,
        mat::GRASS | mat::PATH | mat::SAND | mat::WATER | mat::LAVA
    )
}
