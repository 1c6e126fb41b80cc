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
  ude:
    arch_name: UDEModel
    arch_path: .ude.ude_model
    d_embed: 16
    trainable: []
    encoder:
      arch_path: .ude.cond_transformer
      arch_name: EncoderModel
      max_seq_length: 40
      d_audio: 12
      d_text: 10
      d_speech: 14
      d_word: 8
      n_emo: 8
      n_ids: 30
      d_model: 32
      d_inner: 48
      n_head: 4
      n_layers: 2
      dropout: 0.1
    decoder:
      d_model: 32
      d_latent: 32
      n_mlp: 1
      l_latent: 1
    gpt:
      arch_name: CrossCondGPT
      arch_path: .ude.cross_cond_gpt
      gpt_base:
        arch_name: CrossCondGPTBase
        arch_path: .ude.cross_cond_gpt
        d_ids_model: 16
        d_cond_model: 32
        d_latent: 32
        n_tokens: 169
        n_positions: 96
        drop: 0.1
        block_size: 48
        attn_pdrop: 0.1
        resid_pdrop: 0.1
        n_layers: 2
        n_head: 4
      gpt_head:
        t2m:
          body:
            arch_path: .ude.cross_cond_gpt
            arch_name: CrossCondGPTHead
            d_model: 32
            d_latent: 32
            n_tokens: 43
            n_positions: 96
            drop: 0.1
            block_size: 48
            attn_pdrop: 0.1
            resid_pdrop: 0.1
            n_layers: 1
            n_head: 4
        a2m:
          body:
            arch_path: .ude.cross_cond_gpt
            arch_name: CrossCondGPTHead
            d_model: 32
            d_latent: 32
            n_tokens: 43
            n_positions: 96
            drop: 0.1
            block_size: 48
            attn_pdrop: 0.1
            resid_pdrop: 0.1
            n_layers: 1
            n_head: 4
        s2m:
          body:
            arch_path: .ude.cross_cond_gpt
            arch_name: CrossCondGPTHead
            d_model: 32
            d_latent: 32
            n_tokens: 43
            n_positions: 96
            drop: 0.1
            block_size: 48
            attn_pdrop: 0.1
            resid_pdrop: 0.1
            n_layers: 1
            n_head: 4
          left:
            arch_path: .ude.cross_cond_gpt
            arch_name: CrossCondGPTHead
            d_model: 32
            d_latent: 32
            n_tokens: 43
            n_positions: 96
            drop: 0.1
            block_size: 48
            attn_pdrop: 0.1
            resid_pdrop: 0.1
            n_layers: 1
            n_head: 4
          right:
            arch_path: .ude.cross_cond_gpt
            arch_name: CrossCondGPTHead
            d_model: 32
            d_latent: 32
            n_tokens: 43
            n_positions: 96
            drop: 0.1
            block_size: 48
            attn_pdrop: 0.1
            resid_pdrop: 0.1
            n_layers: 1
            n_head: 4
  perception:
    all:
      arch_path: .perception.motion_vae.model
      arch_name: MotionEncoderV1
      d_input: 75
      d_model: 32
      d_inner: 48
      n_head: 4
      n_layer: 2
      dropout: 0.1
      activation: gelu
train:
  checkpoints:
    perception:
      all: pretrained_models/perception/motionvae_best.pth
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
    ude: pretrained_models/ude2/ude2_best.pth
