commands:
- locoharv dataset generate --images 500 --seed 0 --out data/train500
- 'locoharv dataset generate --images 200 --seed 1 --out data/heldout200   # held
  out'
- locoharv dataset generate --images 700 --seed 2 --out data/train700s2
- locoharv detector train --data data/train500/dataset.yaml --heldout data/heldout.yaml
  --epochs 40 --out runs/detector
- locoharv detector train --data data/train500/dataset.yaml,data/train700s2/dataset.yaml
  --heldout data/heldout200/dataset.yaml --epochs 10 --out runs/detector_stage2 --init-weights
  runs/detector/train/weights/last.pt
stage2:
  train:
    data: /work/runs/detector_stage2/dataset.yaml
    epochs: 10
    imgsz: 320
    batch: 16
    workers: 2
    device: cpu
    amp: false
    pretrained: /work/runs/detector/train/weights/last.pt
    seed: 0
    deterministic: true
    close_mosaic: 5
    patience: 100
    project: /work/runs/detector_stage2
    name: train
    exist_ok: true
    plots: false
    verbose: false
  ultralytics_args:
    task: segment
    mode: train
    model: yolov8n-seg.yaml
    data: /work/runs/detector_stage2/dataset.yaml
    epochs: 10
    time: null
    patience: 100
    batch: 16
    imgsz: 320
    save: true
    save_period: -1
    cache: false
    device: cpu
    workers: 2
    project: /work/runs/detector_stage2
    name: train
    exist_ok: true
    pretrained: /work/runs/detector/train/weights/last.pt
    cls_remap: true
    optimizer: auto
    verbose: false
    seed: 0
    deterministic: true
    single_cls: false
    rect: false
    cos_lr: false
    close_mosaic: 5
    resume: false
    amp: false
    fraction: 1.0
    profile: false
    freeze: null
    multi_scale: 0.0
    compile: false
    channels_last: null
    overlap_mask: true
    mask_ratio: 4
    dropout: 0.0
    val: true
    split: val
    save_json: false
    conf: null
    iou: 0.7
    max_det: 300
    quantize: null
    dnn: false
    plots: false
    nms: null
    source: null
    vid_stride: 1
    stream_buffer: false
    visualize: false
    augment: false
    agnostic_nms: false
    classes: null
    retina_masks: false
    embed: null
    show: false
    save_frames: false
    save_txt: false
    save_conf: false
    save_crop: false
    show_labels: true
    show_conf: true
    show_boxes: true
    line_width: null
    format: torchscript
    optimize: false
    dynamic: false
    simplify: true
    opset: null
    workspace: null
    lr0: 0.01
    lrf: 0.01
    momentum: 0.937
    weight_decay: 0.0005
    warmup_epochs: 3.0
    warmup_momentum: 0.8
    warmup_bias_lr: 0.1
    distill_model: null
    dis: 6.0
    box: 7.5
    cls: 0.5
    cls_pw: 0.0
    dfl: 1.5
    pose: 12.0
    kobj: 1.0
    rle: 1.0
    angle: 1.0
    dlog: 1.0
    dgrad: 0.5
    dlam: 1.0
    nbs: 64
    hsv_h: 0.015
    hsv_s: 0.7
    hsv_v: 0.4
    degrees: 0.0
    translate: 0.1
    scale: 0.5
    shear: 0.0
    perspective: 0.0
    flipud: 0.0
    fliplr: 0.5
    bgr: 0.0
    mosaic: 1.0
    mixup: 0.0
    cutmix: 0.0
    copy_paste: 0.0
    copy_paste_mode: flip
    auto_augment: randaugment
    erasing: 0.4
    cfg: null
    tracker: tracktrack.yaml
    save_dir: /work/runs/detector_stage2/train
  locoharv:
    model: yolov8n-seg.yaml
    batch: 16
    workers: 2
    seed: 0
    threads: 2
    close_mosaic: 5
    patience: 100
    export_hw:
    - 256
    - 320
    opset: 12
  versions:
    ultralytics: 8.4.190
    torch: 2.14.1+cu130
  merged_dataset:
    train:
    - /work/data/train500/images/train
    - /work/data/train700s2/images/train
    val:
    - /work/data/train500/images/val
    - /work/data/train700s2/images/val
    names:
      0: avocado
    merged_from:
    - /work/data/train500/dataset.yaml
    - /work/data/train700s2/dataset.yaml
stage1:
  train:
    data: /work/data/train500/dataset.yaml
    epochs: 40
    imgsz: 320
    batch: 16
    workers: 2
    device: cpu
    amp: false
    pretrained: false
    seed: 0
    deterministic: true
    close_mosaic: 5
    patience: 100
    project: /work/runs/detector
    name: train
    exist_ok: true
    plots: false
    verbose: false
  ultralytics_args:
    task: segment
    mode: train
    model: yolov8n-seg.yaml
    data: /work/data/train500/dataset.yaml
    epochs: 40
    time: null
    patience: 100
    batch: 16
    imgsz: 320
    save: true
    save_period: -1
    cache: false
    device: cpu
    workers: 2
    project: /work/runs/detector
    name: train
    exist_ok: true
    pretrained: false
    cls_remap: true
    optimizer: auto
    verbose: false
    seed: 0
    deterministic: true
    single_cls: false
    rect: false
    cos_lr: false
    close_mosaic: 5
    resume: false
    amp: false
    fraction: 1.0
    profile: false
    freeze: null
    multi_scale: 0.0
    compile: false
    channels_last: null
    overlap_mask: true
    mask_ratio: 4
    dropout: 0.0
    val: true
    split: val
    save_json: false
    conf: null
    iou: 0.7
    max_det: 300
    quantize: null
    dnn: false
    plots: false
    nms: null
    source: null
    vid_stride: 1
    stream_buffer: false
    visualize: false
    augment: false
    agnostic_nms: false
    classes: null
    retina_masks: false
    embed: null
    show: false
    save_frames: false
    save_txt: false
    save_conf: false
    save_crop: false
    show_labels: true
    show_conf: true
    show_boxes: true
    line_width: null
    format: torchscript
    optimize: false
    dynamic: false
    simplify: true
    opset: null
    workspace: null
    lr0: 0.01
    lrf: 0.01
    momentum: 0.937
    weight_decay: 0.0005
    warmup_epochs: 3.0
    warmup_momentum: 0.8
    warmup_bias_lr: 0.1
    distill_model: null
    dis: 6.0
    box: 7.5
    cls: 0.5
    cls_pw: 0.0
    dfl: 1.5
    pose: 12.0
    kobj: 1.0
    rle: 1.0
    angle: 1.0
    dlog: 1.0
    dgrad: 0.5
    dlam: 1.0
    nbs: 64
    hsv_h: 0.015
    hsv_s: 0.7
    hsv_v: 0.4
    degrees: 0.0
    translate: 0.1
    scale: 0.5
    shear: 0.0
    perspective: 0.0
    flipud: 0.0
    fliplr: 0.5
    bgr: 0.0
    mosaic: 1.0
    mixup: 0.0
    cutmix: 0.0
    copy_paste: 0.0
    copy_paste_mode: flip
    auto_augment: randaugment
    erasing: 0.4
    cfg: null
    tracker: tracktrack.yaml
    save_dir: /work/runs/detector/train
  locoharv:
    model: yolov8n-seg.yaml
    batch: 16
    workers: 2
    seed: 0
    threads: 2
    close_mosaic: 5
    patience: 100
    export_hw:
    - 256
    - 320
    opset: 12
  data:
    train: 'generate_dataset(scenes=(''orchard'',''lab''), images=500, seed=0, out=''data/train500'')  #
      425 train, 75 val'
    heldout: 'generate_dataset(scenes=(''orchard'',''lab''), images=200, seed=1, out=''data/heldout200'')  #
      all 200 as val'
    randomization: RandomizationConfig() defaults (locoharv.experiments.dataset)
  versions:
    ultralytics: 8.4.190
    torch: 2.14.1+cu130
