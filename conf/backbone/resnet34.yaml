# timm ResNet-34 + FPN, the paper's backbone; set pretrained=true where ImageNet weights can be fetched
name: resnet34
pretrained: false
