# kubectl create namespace genepi
# kubectl -n genepi create secret generic genepi-token --from-literal=token=$(openssl rand -hex 16)
# kubectl -n genepi apply -k deploy/k8s
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - replay.yaml
  - learner.yaml
  - evaluator.yaml
  - actors.yaml
images:
  - name: genepi
    newName: genepi
    newTag: latest
