# Models for `oval label DATASET --adapters real --models-config configs/models.example.yaml`.
# Paths are relative to this file. API keys are never written here: name an environment variable.
detector:                       # YOLOE with the vocabulary baked in: oval models export yoloe --checkpoint ...
  path: ../models/yoloe-11l-seg.onnx
  conf: 0.25
  iou: 0.7
segmentor:                      # SAM: oval models export sam --checkpoint sam_vit_h_4b8939.pth --model-type vit_h
  encoder: ../models/sam_vit_h_encoder.onnx
  decoder: ../models/sam_vit_h_decoder.onnx
captioner:                      # python dam_server.py --model-path nvidia/DAM-3B ... (no /v1 in the URL)
  base_url: http://dam-host:8000
  model: describe_anything_model
  max_concurrency: 4
  view_size: 384                # DAM-3B's SigLIP input: each request is downscaled to what DAM sees
  view_steps: 4                 # downscale factors rounded up to powers of 2^(-1/4): a frame's objects share sizes
condenser:                      # vllm serve Qwen/Qwen3-8B
  base_url: http://qwen-host:8000/v1
  model: Qwen/Qwen3-8B
  api_key_env: OVAL_VLLM_API_KEY
judge:                          # vllm serve Qwen/Qwen3-VL-30B-A3B-Instruct --limit-mm-per-prompt.video 0
  base_url: http://qwen-vl-host:8000/v1
  model: Qwen/Qwen3-VL-30B-A3B-Instruct
  api_key_env: OVAL_VLLM_API_KEY
  max_concurrency: 64
