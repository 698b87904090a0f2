"""The Python side of importance-cli, as a library; the programs in scripts/ are thin command lines over it.

Models and export:
- model: the importance model (I3D, the interaction graph, graph convolutions), its presets and variants
- detector: the box-only torchvision detectors, the tiny and small synthetic ones
- graph_passes: exact ONNX graph rewrites applied after export
- onnx_export: export to ONNX under the model contract, with metadata, verified against PyTorch
- yolo: YOLOX and Ultralytics ONNX detectors wrapped under the detector contract (export.py yolo)
- yolo_reference: the independent numpy reference of those detectors' recipes that the wrap is verified against

Pipelines:
- reference: the Python reference pipeline (ffmpeg decoding, the contract's resize, onnxruntime)
- torch_pipeline: the exported models rebuilt and run in PyTorch eager mode

Data and training:
- synth: the synthetic world (scenes, rendering, labels, importance rules) and its clips
- dataset: the training data set (reading, preprocessing, slots and targets, batches, folds)
- metrics: IoU and the AP of `importance-cli eval`
- training: the paper's loss and optimiser, k-fold training, the test report
- detector_training: training a small detector on synthetic frames
- toi: TOI annotations (KITTI) to eval ground truth
- console: train.py's progress messages

Measurements:
- directional: the paired-scene directional measurement
- ablation: the tables of an ablation run
- bench: the performance benchmark
"""
