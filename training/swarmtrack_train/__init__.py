"""Training pipeline for swarmtrack's drone detector (PyTorch; never a runtime dependency).

Modules: datasets (YOLO folders, augmentation), halmstad (real-video converter), synthetic
(simulator-based generator), model (YOLOv6-style network), assigner (task-aligned assigner),
loss (varifocal + GIoU), checkpoint (save/load), train (CLI), evaluate (mAP, precision/recall),
postprocess (the detector's decode + NMS), audit (per video), export (ONNX + manifest).
"""
