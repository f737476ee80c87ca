//! World-model configuration. `paper()` holds the values of spec emerald.md §3–§5 and the
//! paper's appendix tables; `tiny()` is a configuration small enough for tests on lavapipe.

/// Sizes of the world model.
#[derive(Debug, Clone, PartialEq)]
pub struct WmConfig {
    /// Square image side (64); the encoder halves it once per stage down to `grid`.
    pub image: usize,
    /// Encoder stage widths (32, 64, 128, 256); the decoder mirrors them.
    pub channels: Vec<usize>,
    /// Residual blocks per stage (1).
    pub res_blocks: usize,
    /// Latent grid side (4): grid² positions.
    pub grid: usize,
    /// Groups per position and classes per group (32 × 32).
    pub groups: usize,
    pub classes: usize,
    /// Width of the latent projection's 1×1 conv (128) and of the model (512).
    pub proj_channels: usize,
    pub width: usize,
    /// Temporal transformer: blocks, heads, FFN width, left context (4, 8, 1024, 64).
    pub blocks: usize,
    pub heads: usize,
    pub ffn: usize,
    pub context: usize,
    pub dropout: f32,
    /// Actions (17 in Crafter).
    pub actions: usize,
    /// MaskGIT predictor: width 256, 2 blocks, 8 heads, FFN 512, token embedding width per
    /// group (40: 32 × 40 + 256 = 1536 per position, the paper's table; see `model/mod.rs`).
    pub mask_width: usize,
    pub mask_blocks: usize,
    pub mask_heads: usize,
    pub mask_ffn: usize,
    pub token_embed: usize,
    /// Reward/continue heads: MLP width and depth (512, 2); twohot bins (255).
    pub head_width: usize,
    pub head_layers: usize,
    pub bins: usize,
    /// Weights of the reconstruction (1) and MaskGIT (0.5) loss terms (spec §6).
    pub rec_scale: f32,
    pub mask_scale: f32,
    /// The reward head also reads the previous step, z_{t−1} (through a latent projection of
    /// its own) and the one-hot a_{t−1}, beside z_t and h_t (false: the paper's head). A
    /// reward of the previous step (identity's [a_{t−1} = symbol_{t−1}]) is otherwise only
    /// in h, which the other losses flatten before the reward is learned (BENCHMARKS.md,
    /// issue 24 and 34).
    pub reward_prev: bool,
    /// Latent tokens whose KL is summed before the free-nats clip of L_dyn and L_rep (spec
    /// §6 `[?]`): 0 for a grid position's G tokens (our reading of the paper), else this
    /// many (1: each token; grid²·G: the whole frame, as DreamerV3 sums its latent).
    pub free_nats_tokens: usize,
}

impl WmConfig {
    pub fn paper() -> WmConfig {
        WmConfig {
            image: 64,
            channels: vec![32, 64, 128, 256],
            res_blocks: 1,
            grid: 4,
            groups: 32,
            classes: 32,
            proj_channels: 128,
            width: 512,
            blocks: 4,
            heads: 8,
            ffn: 1024,
            context: 64,
            dropout: 0.1,
            actions: 17,
            mask_width: 256,
            mask_blocks: 2,
            mask_heads: 8,
            mask_ffn: 512,
            token_embed: 40,
            head_width: 512,
            head_layers: 2,
            bins: 255,
            rec_scale: 1.0,
            mask_scale: 0.5,
            reward_prev: false,
            free_nats_tokens: 0,
        }
    }

    /// The paper's layout at a size a CPU adapter (lavapipe) trains in seconds per step:
    /// 64×64 images and the 4×4 grid kept, widths about a quarter.
    pub fn cpu() -> WmConfig {
        WmConfig {
            channels: vec![8, 16, 32, 64],
            groups: 8,
            classes: 8,
            proj_channels: 16,
            width: 128,
            blocks: 2,
            heads: 4,
            ffn: 256,
            context: 16,
            mask_width: 64,
            mask_blocks: 1,
            mask_heads: 4,
            mask_ffn: 128,
            token_embed: 8,
            head_width: 128,
            ..WmConfig::paper()
        }
    }

    /// 8×8 images, two stages to a 2×2 grid, 4 groups of 4 classes, width 16.
    pub fn tiny() -> WmConfig {
        WmConfig {
            image: 8,
            channels: vec![4, 8],
            res_blocks: 1,
            grid: 2,
            groups: 4,
            classes: 4,
            proj_channels: 4,
            width: 16,
            blocks: 1,
            heads: 2,
            ffn: 32,
            context: 4,
            dropout: 0.0,
            actions: 3,
            mask_width: 8,
            mask_blocks: 1,
            mask_heads: 2,
            mask_ffn: 16,
            token_embed: 3,
            head_width: 16,
            head_layers: 1,
            bins: 255,
            rec_scale: 1.0,
            mask_scale: 0.5,
            reward_prev: false,
            free_nats_tokens: 0,
        }
    }

    /// Latent tokens per frame (grid² · groups = 512 for the paper).
    pub fn tokens(&self) -> usize {
        self.grid * self.grid * self.groups
    }
    /// Logits per position (groups · classes = 1024).
    pub fn latent_channels(&self) -> usize {
        self.groups * self.classes
    }
    /// Checks the sizes fit together; a message says which do not.
    pub fn validate(&self) -> Result<(), String> {
        let mut side = self.image;
        for _ in &self.channels {
            side /= 2;
        }
        if side != self.grid || self.image != self.grid << self.channels.len() {
            return Err(format!(
                "image {} halved {} times is not the grid {}",
                self.image,
                self.channels.len(),
                self.grid
            ));
        }
        if self.free_nats_tokens > 0 && !self.tokens().is_multiple_of(self.free_nats_tokens) {
            return Err(format!(
                "free_nats_tokens {} must divide the {} latent tokens of a frame (0: a position's {})",
                self.free_nats_tokens,
                self.tokens(),
                self.groups
            ));
        }
        if !self.width.is_multiple_of(self.heads)
            || !self.mask_width.is_multiple_of(self.mask_heads)
        {
            return Err("widths must be divisible by their head counts".into());
        }
        Ok(())
    }
}
