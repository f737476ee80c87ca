//! The keys of `play`, per environment. Crafter's are the Python package's `run_gui.py`
//! (crafter 1.8.3: WASD to move, space to interact, tab to sleep, R T F P to place, 1–6 to
//! make), plus N for noop (`run_gui.py` takes noop when no key is held). Key names are
//! the window's (`a`, `space`, `tab`, `1`, …); the window layer maps its own key codes to them.

use crate::envs::EnvSpec;
use crate::envs::crafter::data;
use crate::envs::tasks::Task;

/// One key: its name, the action it takes and what the action does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Binding {
    pub key: &'static str,
    pub action: usize,
    pub label: &'static str,
}

const fn b(key: &'static str, action: usize, label: &'static str) -> Binding {
    Binding { key, action, label }
}

const CRAFTER: [Binding; 17] = [
    b("a", 1, "move_left"),
    b("d", 2, "move_right"),
    b("w", 3, "move_up"),
    b("s", 4, "move_down"),
    b("space", 5, "do"),
    b("tab", 6, "sleep"),
    b("r", 7, "place_stone"),
    b("t", 8, "place_table"),
    b("f", 9, "place_furnace"),
    b("p", 10, "place_plant"),
    b("1", 11, "make_wood_pickaxe"),
    b("2", 12, "make_stone_pickaxe"),
    b("3", 13, "make_iron_pickaxe"),
    b("4", 14, "make_wood_sword"),
    b("5", 15, "make_stone_sword"),
    b("6", 16, "make_iron_sword"),
    b("n", 0, "noop"),
];

const CATCH: [Binding; 3] = [b("a", 0, "left"), b("s", 1, "stay"), b("d", 2, "right")];
const IDENTITY: [Binding; 4] = [
    b("1", 0, "symbol 1"),
    b("2", 1, "symbol 2"),
    b("3", 2, "symbol 3"),
    b("4", 3, "symbol 4"),
];
const MEMORY: [Binding; 2] = [b("1", 0, "cue 1"), b("2", 1, "cue 2")];

/// Atari: action k on the k-th of these keys (ALE's minimal action sets have ≤ 18).
const ATARI_KEYS: [&str; 18] = [
    "0", "1", "2", "3", "4", "5", "6", "7", "8", "9", "q", "w", "e", "r", "t", "y", "u", "o",
];
const ATARI_LABELS: [&str; 18] = [
    "action 0",
    "action 1",
    "action 2",
    "action 3",
    "action 4",
    "action 5",
    "action 6",
    "action 7",
    "action 8",
    "action 9",
    "action 10",
    "action 11",
    "action 12",
    "action 13",
    "action 14",
    "action 15",
    "action 16",
    "action 17",
];

/// The keys of `spec` with `actions` actions, and the action taken when a step comes with
/// no key held (Crafter's and Atari's noop; the tasks' "stay" or first action).
pub fn bindings(spec: &EnvSpec, actions: usize) -> (Vec<Binding>, usize) {
    match spec.task() {
        Some(Task::Catch) => (CATCH.to_vec(), 1),
        Some(Task::Identity) => (IDENTITY.to_vec(), 0),
        Some(Task::Memory) => (MEMORY.to_vec(), 0),
        None if spec.is_crafter() => (CRAFTER.to_vec(), 0),
        None => (
            (0..actions.min(ATARI_KEYS.len()))
                .map(|k| b(ATARI_KEYS[k], k, ATARI_LABELS[k]))
                .collect(),
            0,
        ),
    }
}

/// The action a key takes, if it is bound.
pub fn action_of(bindings: &[Binding], key: &str) -> Option<usize> {
    bindings.iter().find(|b| b.key == key).map(|b| b.action)
}

/// An action's name for the panel (Crafter's from its data, else the binding's label).
pub fn action_name(spec: &EnvSpec, bindings: &[Binding], action: usize) -> String {
    if spec.is_crafter()
        && let Some(n) = data::ACTIONS.get(action)
    {
        return n.to_string();
    }
    bindings
        .iter()
        .find(|b| b.action == action)
        .map_or_else(|| format!("action {action}"), |b| b.label.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crafter_keys_are_run_gui_and_cover_every_action_once() {
        let spec = EnvSpec::parse("crafter").expect("spec");
        let (keys, idle) = bindings(&spec, data::NUM_ACTIONS);
        assert_eq!(idle, 0);
        let mut actions: Vec<usize> = keys.iter().map(|k| k.action).collect();
        actions.sort();
        assert_eq!(actions, (0..data::NUM_ACTIONS).collect::<Vec<_>>());
        for k in &keys {
            assert_eq!(k.label, data::ACTIONS[k.action], "{}", k.key);
        }
        assert_eq!(action_of(&keys, "space"), Some(5));
        assert_eq!(action_of(&keys, "w"), Some(3));
        assert_eq!(action_of(&keys, "z"), None);
    }

    #[test]
    fn tasks_have_a_key_per_action() {
        for t in Task::ALL {
            let spec = EnvSpec::parse(t.name()).expect("spec");
            let (keys, idle) = bindings(&spec, t.num_actions());
            assert_eq!(keys.len(), t.num_actions(), "{}", t.name());
            assert!(idle < t.num_actions());
        }
    }
}
