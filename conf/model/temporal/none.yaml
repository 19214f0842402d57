# Current frame only (the "no temporal module" rows of TEX-Drive Table 4).
name: none
dim: ${model.width}
