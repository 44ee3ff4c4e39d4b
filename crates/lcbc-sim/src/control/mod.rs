//! Reference controllers: the user policy π_user that the learned controller
//! imitates (paper L_π) and that `lcbc simulate --controller reference` runs.
//! Both are clipped to their env's action box.

pub mod dubins;
pub mod pendulum;
