# The UniTeD network from a size preset of united.model.presets (cpu | paper); every key below overrides it.
_target_: united.model.UniTeD.from_preset
_convert_: all
name: paper
anchors: ${anchors.files}
planning_flavour: trajectory
backbone: ${backbone}
diffusion: ${diffusion}
paradigm: ${paradigm}
memory: ${memory}
ars: ${ars}
num_views: 8
image_hw: ${data.image_hw}
# the first decoder block refines each query's clean anchor (anchor) or the noisy x_t as DiffusionDrive (sample)
refine_from: anchor
