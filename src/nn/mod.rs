//! Neural-network layers on the engine's tape, with a parameter registry of stable dotted
//! names and the initialisations of the spec.

pub mod checkpoint;
pub mod init;
pub mod layers;
pub mod params;

pub use init::Init;
pub use layers::{
    BiTransformerBlock, BlockKv, Conv2d, ConvTranspose2d, Dropout, Embedding, LayerNorm, Linear,
    Mlp, RelTransformerBlock, ResBlock,
};
pub use params::{ParamBuilder, Params};
