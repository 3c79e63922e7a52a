# timm ResNet-18 + FPN (merged into the model preset's backbone settings); no downloadable weights here
name: resnet18
pretrained: false
