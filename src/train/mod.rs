//! Training E.T. from expert demonstrations: samples and batches ([`data`], language from
//! [`crate::tokenize`]), expert frames and the feature cache ([`frames`]), failed moves
//! the experts never make ([`failed_moves`]), corrective
//! demonstrations ([`corrective`]), the objective ([`loss`]; ET-CLIP's auxiliary object loss:
//! [`clip_loss`], over CLIP frames cached by [`clip_frames`]), the loop ([`trainer`], writing
//! [`crate::policy::checkpoint`] folders) and the command-line entry points ([`command`]). CLIP's own
//! pretraining on captioned stub renders ([`clip_pretrain`], `etclip pretrain-clip` in [`clip_command`])
//! lives here too: the model is [`crate::clip`]'s, the data and loop are training's.

pub mod clip_bench;
pub mod clip_command;
pub mod clip_frames;
pub mod clip_loss;
pub mod clip_pretrain;
pub mod command;
pub mod corrective;
pub mod data;
pub mod failed_moves;
pub mod frames;
pub mod loss;
pub mod trainer;
