# config_exp1.yaml's shape at the widths of scripts/official_fixtures.py (seed 1)
model:
  vqvae:
    t2m:
      body:
        vqencoder:
          arch_path: .ude.seqvq
          arch_name: VQEncoderV1
          input_size: 75
          channels:
          - 12
          - 16
          n_down: 2
          hidden_dim: 2048
          num_layers: 2
          num_heads: 4
          dropout: 0.1
          activation: gelu
        vqdecoder:
          arch_path: .ude.seqvq
          arch_name: VQDecoderV2
          input_size: 16
          channels:
          - 20
          - 20
          - 75
          n_resblk: 3
          n_up: 2
          activation: gelu
          unet_channels:
          - 8
          - 12
          - 16
        quantizer:
          arch_path: .ude.seqvq
          arch_name: Quantizer
          n_e: 40
          e_dim: 16
          beta: 1.0
    a2m:
      body:
        vqencoder:
          arch_path: .ude.seqvq
          arch_name: VQEncoderV1
          input_size: 75
          channels:
          - 12
          - 16
          n_down: 2
          hidden_dim: 2048
          num_layers: 2
          num_heads: 4
          dropout: 0.1
          activation: gelu
        vqdecoder:
          arch_path: .ude.seqvq
          arch_name: VQDecoderV2
          input_size: 16
          channels:
          - 20
          - 20
          - 75
          n_resblk: 3
          n_up: 2
          activation: gelu
          unet_channels:
          - 8
          - 12
          - 16
        quantizer:
          arch_path: .ude.seqvq
          arch_name: Quantizer
          n_e: 40
          e_dim: 16
          beta: 1.0
    s2m:
      body:
        vqencoder:
          arch_path: .ude.seqvq
          arch_name: VQEncoderV1
          input_size: 75
          channels:
          - 12
          - 16
          n_down: 2
          hidden_dim: 2048
          num_layers: 2
          num_heads: 4
          dropout: 0.1
          activation: gelu
        vqdecoder:
          arch_path: .ude.seqvq
          arch_name: VQDecoderV3
          input_size: 16
          channels:
          - 20
          - 20
          - 75
          n_resblk: 3
          n_up: 2
          activation: gelu
          hidden_dims: 24
          num_layers: 2
          num_heads: 4
          dropout: 0.1
        quantizer:
          arch_path: .ude.seqvq
          arch_name: Quantizer
          n_e: 40
          e_dim: 16
          beta: 1.0
      left:
        vqencoder:
          arch_path: .ude.seqvq
          arch_name: VQEncoderV1
          input_size: 12
          channels:
          - 12
          - 16
          n_down: 2
          hidden_dim: 1024
          num_layers: 2
          num_heads: 4
          dropout: 0.1
          activation: gelu
        vqdecoder:
          arch_path: .ude.seqvq
          arch_name: VQDecoderV1
          input_size: 16
          channels:
          - 16
          - 12
          - 12
          n_resblk: 3
          n_up: 2
          activation: gelu
        quantizer:
          arch_path: .ude.seqvq
          arch_name: Quantizer
          n_e: 24
          e_dim: 16
          beta: 1.0
      right:
        vqencoder:
          arch_path: .ude.seqvq
          arch_name: VQEncoderV1
          input_size: 12
          channels:
          - 12
          - 16
          n_down: 2
          hidden_dim: 1024
          num_layers: 2
          num_heads: 4
          dropout: 0.1
          activation: gelu
        vqdecoder:
          arch_path: .ude.seqvq
          arch_name: VQDecoderV1
          input_size: 16
          channels:
          - 16
          - 12
          - 12
          n_resblk: 3
          n_up: 2
          activation: gelu
        quantizer:
          arch_path: .ude.seqvq
          arch_name: Quantizer
          n_e: 24
          e_dim: 16
          beta: 1.0
eval:
  checkpoints:
    vqvae:
      t2m:
        body: pretrained_models/vqvae/t2m/vqvae_best.pth
      a2m:
        body: pretrained_models/vqvae/a2m/vqvae_best.pth
      s2m:
        body: pretrained_models/vqvae/s2m/vqvae_body_best.pth
        left: pretrained_models/vqvae/s2m/vqvae_left_best.pth
        right: pretrained_models/vqvae/s2m/vqvae_right_best.pth
