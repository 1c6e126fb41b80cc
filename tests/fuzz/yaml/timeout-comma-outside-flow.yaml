# config_exp1.yaml's s  - 16
          , 12
          - 12
              # cconfighan