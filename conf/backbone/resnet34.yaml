# timm ResNet-34 + FPN, the paper's backbone. pretrained: false | true (ImageNet via timm) | a weights file path
name: resnet34
pretrained: false
