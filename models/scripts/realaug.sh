# Sourced by real_train.sh and long_train.sh (with REAL_TRAIN set): the real-scan augmentation
# of real_train.sh's runs B, C, D and long_train.sh's F: GT-box sampling from the real train frames' cars up to 8 per
# frame, object dropout 0.3, beam dropout 0.3:0.3 (then the config's flip, rotation, scaling).
# shellcheck shell=bash
# shellcheck disable=SC2034  # used by the sourcing script
REALAUG=(--gt-db "$REAL_TRAIN:train" --gt-target 8 --object-dropout 0.3 --beam-dropout 0.3:0.3)
