//! CLIP ViT vision encoder (placeholder until implemented).
